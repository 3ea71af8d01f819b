"""Where the SIFT stage's time goes, and how its scheduling on the cores compares (issue 15).

On fountain-P11 0-1-2 at 1536 x 1024 (as ``bench/bench_stages.py``):
- per image, CPU time of the calling thread with OpenCV's own threads off (the best of
  ``--repeat``): grey conversion and resize, ``detect`` (Gaussian pyramid, extrema,
  orientations), the descriptors (``detectAndCompute`` minus ``detect``), and the keypoints'
  conversion to an array (a list of ``KeyPoint.pt`` against ``cv2.KeyPoint_convert``);
- the three images' SIFT three ways, interleaved round by round so that the shared machine's
  load hits each alike: ``features.detect_images`` (one thread per image, OpenCV's threads
  off), the same with OpenCV's threads on (the stage before 2026-12-16), one image after
  another with OpenCV's threads;
- SIFT + matching + robust F of the three pairs two ways: the stages in sequence (as
  ``pipeline.reconstruct``) and overlapped (two workers: images 0 and 1, then image 2's SIFT
  beside the matching and F of pair 0-1);
- ``reconstruct`` + ``refine`` end to end with the SIFT stage of before and of now.
Wall time is the best of the rounds, CPU time (the process's) the median. Every variant's
features, matches, F and inliers are asserted identical to ``detect_images``' and the
sequence's.

Writes the section "sift" of docs/benchmarks.md and bench/results.json (bench/record.py).
Run: .venv/bin/python bench/bench_sift.py [DATA_DIR] [--repeat 5] [--no-write]
"""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import Figure, best, record  # noqa: E402

from threeview import features, pipeline  # noqa: E402
from threeview.views import PAIRS  # noqa: E402


def breakdown(image, repeat):
    """CPU seconds of one image's steps, OpenCV's threads off."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    scale = 1536 / max(grey.shape)
    t_prep, small = best(lambda: cv2.resize(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), None, fx=scale, fy=scale,
                                            interpolation=cv2.INTER_AREA), repeat, time.thread_time)
    sift = cv2.SIFT_create(nfeatures=features.N_FEATURES, contrastThreshold=features.CONTRAST_THRESHOLD)
    t_detect, _ = best(lambda: sift.detect(small, None), repeat, time.thread_time)
    t_all, (kps, _) = best(lambda: sift.detectAndCompute(small, None), repeat, time.thread_time)
    t_list, a = best(lambda: np.array([k.pt for k in kps], np.float64), repeat, time.thread_time)
    t_convert, b = best(lambda: cv2.KeyPoint_convert(kps), repeat, time.thread_time)
    assert np.array_equal(a, b.astype(np.float64))
    return {"prep": t_prep, "detect": t_detect, "descriptors": t_all - t_detect, "list": t_list, "convert": t_convert}


def opencv_threaded(images):
    """The SIFT stage before 2026-12-16: one thread per image, OpenCV's own threads on."""
    with ThreadPoolExecutor(len(images)) as pool:
        return list(pool.map(features.detect, images))


def one_by_one(images):
    return [features.detect(im) for im in images]


def pair(feats, i, j):
    m = features.match(feats[i], feats[j])
    F, mask, _ = features.pair_fundamental(feats[i], feats[j], m)
    return m, F, mask


def in_sequence(images):
    feats = features.detect_images(images)
    return feats, [pair(feats, i, j) for i, j in PAIRS]


def overlapped(images):
    """Images 0 and 1 on the two workers; then image 2's SIFT beside pair 0-1's matching and F."""
    with features.opencv_serial(), ThreadPoolExecutor(2) as pool:
        futures = [pool.submit(features.detect, im) for im in images]
        feats = [futures[0].result(), futures[1].result(), None]
        first = pair(feats, 0, 1)
        feats[2] = futures[2].result()
    return feats, [first, pair(feats, 0, 2), pair(feats, 1, 2)]


def same_features(a, b):
    return all(np.array_equal(x.keypoints, y.keypoints) and np.array_equal(x.descriptors, y.descriptors) for x, y in zip(a, b))


def same_front(a, b):
    return same_features(a[0], b[0]) and all(all(np.array_equal(u, v) for u, v in zip(p, q)) for p, q in zip(a[1], b[1]))


def main():
    argv = sys.argv[1:]
    write = "--no-write" not in argv
    repeat = int(argv[argv.index("--repeat") + 1]) if "--repeat" in argv else 5
    args = [a for k, a in enumerate(argv) if not a.startswith("--") and (k == 0 or argv[k - 1] != "--repeat")]
    root = Path(args[0] if args else os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
    names = [f"{k:04d}.jpg" for k in (0, 1, 2)]
    images = [cv2.imread(str(root / "strecha" / "fountain-P11" / "images" / n)) for n in names]
    loads = [os.getloadavg()[0]]
    print(f"fountain-P11 {names}, {repeat} rounds, {os.cpu_count()} cores, load {loads[0]:.1f}", flush=True)

    with features.opencv_serial():
        parts = [breakdown(im, repeat) for im in images]
    per_image = {k: float(np.mean([p[k] for p in parts])) for k in parts[0]}
    print("  per image (CPU s): " + ", ".join(f"{k} {v:.4f}" for k, v in per_image.items()), flush=True)

    sift_variants = {"detect_images": features.detect_images, "threaded": opencv_threaded, "one_by_one": one_by_one}
    front_variants = {"sequence": in_sequence, "overlapped": overlapped}
    e2e_variants = {"before": opencv_threaded, "now": features.detect_images}
    wall = {k: [] for k in [*sift_variants, *front_variants, *(f"e2e_{k}" for k in e2e_variants)]}
    cpu = {k: [] for k in wall}
    reference = {}

    def timed(key, fn):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        wall[key].append(time.perf_counter() - t)
        cpu[key].append(time.process_time() - c)
        return out

    for r in range(repeat):
        for key, fn in sift_variants.items():
            feats = timed(key, lambda: fn(images))
            reference.setdefault("features", feats)
            assert same_features(feats, reference["features"]), f"{key}: features differ"
        for key, fn in front_variants.items():
            front = timed(key, lambda: fn(images))
            reference.setdefault("front", front)
            assert same_front(front, reference["front"]), f"{key}: matches or F differ"
        for key, stage in e2e_variants.items():
            rec = timed(f"e2e_{key}", lambda: pipeline.refine(_reconstruct_with(images, stage)))
            cams = np.array([[c.focal_length, *c.R.ravel(), *c.t] for c in (*rec.cameras.cameras, *rec.refinement.cameras)])
            reference.setdefault("cameras", cams)
            assert np.array_equal(cams, reference["cameras"]), f"{key}: cameras before or after BA differ"
        loads.append(os.getloadavg()[0])
        print(f"  round {r + 1}: " + ", ".join(f"{k} {v[-1]:.2f}" for k, v in wall.items()) + f" s; load {loads[-1]:.1f}", flush=True)

    best = {k: min(v) for k, v in wall.items()}
    med_cpu = {k: float(np.median(v)) for k, v in cpu.items()}
    figs = [
        Figure("sift.image_cpu_s", "SIFT of one image, CPU", sum(per_image[k] for k in ("prep", "detect", "descriptors", "convert")), "s"),
        Figure("sift.detect_images_s", "SIFT of the three images (detect_images)", best["detect_images"], "s", 0.8),
        Figure("sift.threaded_s", "the same, OpenCV's threads on (before)", best["threaded"], "s"),
        Figure("sift.detect_images_cpu_s", "SIFT of the three images, CPU (detect_images)", med_cpu["detect_images"], "s"),
        Figure("sift.threaded_cpu_s", "the same, OpenCV's threads on (before), CPU", med_cpu["threaded"], "s"),
        Figure("sift.front_sequence_s", "SIFT + matching + F, in sequence", best["sequence"], "s"),
        Figure("sift.front_overlapped_s", "SIFT + matching + F, overlapped", best["overlapped"], "s"),
        Figure("sift.e2e_now_s", "reconstruct + refine (now)", best["e2e_now"], "s", 2.0),
        Figure("sift.e2e_before_s", "reconstruct + refine (SIFT stage before)", best["e2e_before"], "s"),
    ]
    rows = [
        ("grey conversion and resize to 1536 px", per_image["prep"]),
        ("`detect`: Gaussian pyramid (first octave doubled), extrema, orientations", per_image["detect"]),
        (f"descriptors of the {features.N_FEATURES} keypoints kept", per_image["descriptors"]),
        ("keypoints to an array, a list of `KeyPoint.pt` (before)", per_image["list"]),
        ("keypoints to an array, `cv2.KeyPoint_convert` (now)", per_image["convert"]),
    ]
    # (stage, variant, key, the key it is compared with round by round)
    variants = [
        ("SIFT", "`detect_images`: one thread per image, OpenCV's threads off (now)", "detect_images", "detect_images"),
        ("SIFT", "one thread per image, OpenCV's threads on (before)", "threaded", "detect_images"),
        ("SIFT", "one image after another, OpenCV's threads on", "one_by_one", "detect_images"),
        ("SIFT + matching + F", "stages in sequence (`reconstruct`)", "sequence", "sequence"),
        ("SIFT + matching + F", "overlapped: images 0, 1; then image 2 beside pair 0-1", "overlapped", "sequence"),
        ("`reconstruct` + `refine`", "SIFT stage of now", "e2e_now", "e2e_now"),
        ("`reconstruct` + `refine`", "SIFT stage of before", "e2e_before", "e2e_now"),
    ]
    # Same-round ratios: a load that changes between rounds hits both variants of a round alike.
    ratio = {key: float(np.median(np.array(wall[key]) / np.array(wall[base]))) for _, _, key, base in variants}
    figs += [Figure("sift.threaded_ratio", "OpenCV's threads on / off, wall, median of the rounds", ratio["threaded"], "x"),
             Figure("sift.overlapped_ratio", "overlapped / in sequence, wall, median of the rounds", ratio["overlapped"], "x"),
             Figure("sift.e2e_ratio", "end to end, SIFT stage before / now, wall, median of the rounds", ratio["e2e_before"], "x")]
    body = (f"fountain-P11 0-1-2 at 1536 x 1024. One image's steps: CPU time of the calling thread, OpenCV's "
            f"threads off, best of {repeat}, mean of the three images.\n\n| step | CPU |\n|---|---|\n"
            + "\n".join(f"| {label} | {v * 1000:.3g} ms |" for label, v in rows)
            + f"\n\nThe three images, {repeat} rounds with the variants interleaved (load average "
            f"{min(loads):.1f}-{max(loads):.1f}); wall time the best round, CPU time of the process the median "
            "round; "
            "features, matches, F, inliers and the cameras after BA identical in every variant (asserted).\n\n"
            "| stage | variant | wall | wall / the stage's first row, median of the rounds | CPU |\n|---|---|---|---|---|\n"
            + "\n".join(f"| {stage} | {label} | {best[key]:.2f} s | {ratio[key]:.2f} | {med_cpu[key]:.2f} s |"
                        for stage, label, key, _ in variants))
    record("sift", "bench/bench_sift.py", figs, body, write=write)


def _reconstruct_with(images, stage):
    """``pipeline.reconstruct`` with ``stage`` in place of the ``detect_images`` it calls (the A/B of the SIFT stage)."""
    real = pipeline.detect_images
    pipeline.detect_images = lambda ims, **_: stage(ims)
    try:
        return pipeline.reconstruct(images)
    finally:
        pipeline.detect_images = real


if __name__ == "__main__":
    main()
