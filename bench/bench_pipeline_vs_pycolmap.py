"""Wall time of threeview's image pipeline on one full-resolution Strecha triplet (3072 x 2048),
stage by stage, beside pycolmap's own pipeline on the same three images in the same run, and the
accuracy of both against the ground truth.

threeview: the stages of threeview.pipeline.reconstruct and refine called one by one (image read,
SIFT detect, match, robust F, the two-view reports the pipeline prints, the robust initialiser
with its points, bundle adjustment with pycolmap's adjuster), once with
the default max_size=1536 (features on the image downscaled to 1536 x 1024, keypoints mapped
back to full resolution) and once with max_size=None (features at 3072 x 2048); principal point
at the image centre, focal lengths free. Then one end-to-end reconstruct() + refine() call as a check.

pycolmap: extract_features (CPU SIFT, default options, and once with max_image_size=1536 for
features at the same resolution as threeview's default; SIMPLE_PINHOLE, one camera per image,
no focal prior: the JPEGs carry no EXIF), match_exhaustive (CPU), incremental_mapping (with BA)
into a temporary directory.

Run: .venv/bin/python bench/bench_pipeline_vs_pycolmap.py [DATA_DIR] [--scene fountain-P11]
     [--images 0,1,2] [--repeat 1]
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import threeview
from threeview import features, pipeline
from threeview.initialiser import initialise
from threeview.views import PAIRS
from threeview.refine import bundle_adjust
from threeview.datasets import read_strecha_camera

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_strecha_all import rel_errors  # noqa: E402


class Timer:
    def __init__(self):
        self.t = {}

    def __call__(self, name, fn, *a, **k):
        t0 = time.perf_counter()
        out = fn(*a, **k)
        self.t[name] = self.t.get(name, 0.0) + time.perf_counter() - t0
        return out


def accuracy(f, R, t, truth):
    f = np.asarray(f)
    ft = np.array([c.K[0, 0] for c in truth])
    Re, te = rel_errors(R, t, truth)
    return {"f": f, "ferr": np.abs(f - ft) / ft * 100, "R": Re, "t": te}


def run_threeview(paths, truth, max_size):
    import cv2

    T = Timer()
    imgs = [T("image read", cv2.imread, str(p), cv2.IMREAD_COLOR) for p in paths]
    sizes = [(im.shape[1], im.shape[0]) for im in imgs]
    feats = [T("detect (SIFT)", features.detect, im, max_size=max_size) for im in imgs]
    pp = np.array([[(w - 1) / 2.0, (h - 1) / 2.0] for w, h in sizes])
    Fs, inl, ms, counts, every = [], [], [], [], []
    for i, j in PAIRS:
        m = T("match", features.match, feats[i], feats[j])
        a, b = feats[i].keypoints[m[:, 0]], feats[j].keypoints[m[:, 1]]
        F, mask, info = T("robust F", features.pair_fundamental, feats[i], feats[j], m)
        try:
            T("two-view report", threeview.two_view, F, a[mask], b[mask], principal_points=pp[[i, j]],
              f0=float(np.mean([max(s) for s in sizes])), cameras=(i, j))
        except threeview.ThreeViewError:
            pass
        Fs.append(F)
        inl.append(m[mask])
        every.append(m)
        ms.append((a[mask], b[mask]))
        counts.append((len(m), int(info.num_inliers)))
    colour = [im[:, :, ::-1] for im in imgs]
    kps = [f.keypoints for f in feats]
    res, cloud, _ = T("robust initialisation (incl. points)", initialise, Fs, kps, inl, image_sizes=sizes,
                      principal_points=pp, images=colour, matches=every, descriptors=[f.descriptors for f in feats])
    cams = cloud.cameras
    acc_init = accuracy([c.focal_length for c in cams], [c.R for c in cams], [c.t for c in cams], truth)
    ref = T("bundle adjustment", bundle_adjust, cloud, kps, sizes)
    acc = accuracy([c.focal_length for c in ref.cameras], [c.R for c in ref.cameras], [c.t for c in ref.cameras], truth)
    extra = {"keypoints": [len(f.keypoints) for f in feats], "matches/inliers": counts, "points": int(cloud.converged.sum()),
             "warnings": res.warnings, "accuracy before bundle adjustment": fmt_acc(acc_init),
             "reprojection RMS before / after BA (px)": (round(ref.initial_rms_px, 3), round(ref.final_rms_px, 3))}
    # End-to-end check of the public entry points on the already-read images.
    t0 = time.perf_counter()
    pipeline.refine(pipeline.reconstruct(imgs, max_size=max_size))
    extra["reconstruct() + refine() end-to-end, excl. read"] = time.perf_counter() - t0
    return T.t, acc, extra


def run_pycolmap(image_dir, names, truth, max_image_size=None):
    import pycolmap

    T = Timer()
    with tempfile.TemporaryDirectory(prefix="bench-colmap-") as tmp:
        db, out = Path(tmp) / "database.db", Path(tmp) / "sparse"
        out.mkdir()
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_PINHOLE"
        ext = pycolmap.FeatureExtractionOptions()
        if max_image_size:
            ext.max_image_size = max_image_size
        T("extract_features (SIFT, incl. read)", pycolmap.extract_features, db, image_dir, image_names=names,
          camera_mode=pycolmap.CameraMode.PER_IMAGE, reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu)
        T("match_exhaustive (incl. verification)", pycolmap.match_exhaustive, db, device=pycolmap.Device.cpu)
        opts = pycolmap.IncrementalPipelineOptions()
        opts.min_model_size = 3
        opts.multiple_models = False
        opts.random_seed = 0
        recs = T("incremental_mapping (incl. BA)", pycolmap.incremental_mapping, db, image_dir, out, opts)
        d = pycolmap.Database.open(db)
        kp = [d.num_keypoints_for_image(i.image_id) for i in sorted(d.read_all_images(), key=lambda i: i.name)]
        ncam = d.num_cameras()
        d.close()
    extra = {"keypoints": kp, "cameras in database": ncam}
    if not recs:
        return T.t, None, extra | {"error": "no reconstruction"}
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    by = {im.name: im for im in rec.images.values() if im.has_pose}
    if any(n not in by for n in names):
        return T.t, None, extra | {"error": f"registered {len(by)}/3"}
    poses = [by[n].cam_from_world() for n in names]
    f = [rec.cameras[by[n].camera_id].params[0] for n in names]
    acc = accuracy(f, [p.rotation.matrix() for p in poses], [np.asarray(p.translation) for p in poses], truth)
    extra["points"] = rec.num_points3D()
    return T.t, acc, extra


def fmt_acc(acc):
    if acc is None:
        return "FAILED"
    return (f"f = {np.round(acc['f'], 1).tolist()} (err {np.round(acc['ferr'], 2).tolist()} %), "
            f"R err {np.round(acc['R'], 3).tolist()} deg, t err {np.round(acc['t'], 2).tolist()} deg (pairs 01, 02, 12)")


def main():
    default = os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
    argv = sys.argv[1:]
    scene, idx, repeat, args = "fountain-P11", (0, 1, 2), 1, []
    it = iter(argv)
    for a in it:
        if a == "--scene":
            scene = next(it)
        elif a == "--images":
            idx = tuple(int(x) for x in next(it).split(","))
        elif a == "--repeat":
            repeat = int(next(it))
        else:
            args.append(a)
    root = Path(args[0]) if args else Path(default)
    sdir = root / "strecha" / scene
    names = [f"{k:04d}.jpg" for k in idx]
    truth = [read_strecha_camera(sdir / "cameras" / f"{n}.camera") for n in names]
    paths = [sdir / "images" / n for n in names]
    print(f"{scene} images {names}, 3072 x 2048, {os.cpu_count()} cores, best of {repeat} run(s)\n")

    results = {}
    for label, fn in (("threeview, max_size=1536", lambda: run_threeview(paths, truth, 1536)),
                      ("threeview, max_size=None (full res)", lambda: run_threeview(paths, truth, None)),
                      ("pycolmap, default (SIFT at full res)", lambda: run_pycolmap(sdir / "images", names, truth)),
                      ("pycolmap, max_image_size=1536", lambda: run_pycolmap(sdir / "images", names, truth, 1536))):
        best = None
        load0 = os.getloadavg()[0]
        for _ in range(repeat):
            r = fn()
            if best is None or sum(r[0].values()) < sum(best[0].values()):
                best = r
        results[label] = best
        times, acc, extra = best
        print(f"## {label}   (1-min load average before / after: {load0:.2f} / {os.getloadavg()[0]:.2f})")
        for k, v in times.items():
            print(f"  {k:<42} {v:8.3f} s")
        print(f"  {'total':<42} {sum(times.values()):8.3f} s")
        for k, v in extra.items():
            print(f"  {k}: {v}")
        print(f"  accuracy: {fmt_acc(acc)}\n", flush=True)

    tc = sum(results["pycolmap, default (SIFT at full res)"][0].values())
    print("| pipeline | total wall time | ratio pycolmap default / this | max focal err | max R err | max t err |")
    print("|---|---|---|---|---|---|")
    for label, (times, acc, _) in results.items():
        tot = sum(times.values())
        a = ("FAILED", "", "") if acc is None else (f"{max(acc['ferr']):.2f} %", f"{max(acc['R']):.3f} deg", f"{max(acc['t']):.2f} deg")
        print(f"| {label} | {tot:.2f} s | {tc / tot:.1f} | {a[0]} | {a[1]} | {a[2]} |")


if __name__ == "__main__":
    main()
