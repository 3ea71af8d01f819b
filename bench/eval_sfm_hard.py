"""threeview sfm on hard versions of the sinus endoscopy frames (/work/shared/data/endoscopy-sinus,
issue 30), each beside pycolmap's incremental mapping of the same frames with the same known
intrinsics, scored against the same reference poses as bench/eval_sfm_endoscopy.py (its loaders,
its pycolmap baseline and its measures: registered frames, median rotation error of consecutive
pairs, trajectory error as % of the reference path):

  17 frames          the shared frames as a folder (eval_sfm_endoscopy's folder run)
  every k-th         every 2nd, 3rd, 4th frame (9, 6, 5 frames): k times the motion between frames
  blurred            a Gaussian blur of sigma BLUR_SIGMA px (written as PNG, lossless)
  JPEG 60            re-encoded as JPEG at quality JPEG_QUALITY
  MJPG, FFV1         the frames as a video (eval_sfm_endoscopy's videos), keyframes by parallax;
                     the MJPG video also with every frame a keyframe
  mask shifted       the eroded mask shifted by MASK_SHIFT px, past its erosion on two sides: the
                     field of view's dark border inside the mask

threeview runs with CAMERA_MODEL (why: below) and the known intrinsics (``known_focal``, principal point given, held) and
without them, and with them once more with COLMAP's incremental mapping withheld (it finds no
model), so that the model from the chained triplets (sfm/chain.py) maps the frames; pycolmap
with the intrinsics (SIMPLE_PINHOLE held). For a video, pycolmap maps the decoded
frames. Frames not registered are listed with the report's reason.

Run: nice -n 10 .venv/bin/python bench/eval_sfm_hard.py [--write] [--variants LABEL,LABEL] [DATA_DIR]
(--write: the table into docs/hard_sequences.md, with the date and commit).
"""

from __future__ import annotations

import datetime
import os
import sys
import tempfile
import time
from contextlib import nullcontext
from unittest import mock
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_sfm_endoscopy import F_TRUE, PP_TRUE, prepared, reference, run_pycolmap, score, write_video  # noqa: E402
from record import ROOT, commit, replace_section  # noqa: E402

from threeview.sfm import SfmOptions, sfm  # noqa: E402
from threeview.sfm import colmap as colmap_io  # noqa: E402

DOC = ROOT / "docs" / "hard_sequences.md"
BLUR_SIGMA = 2.0
JPEG_QUALITY = 60
#: (x, y) pixels; the mask is eroded by 5 px (eval_sfm_endoscopy.prepared).
MASK_SHIFT = (8, 8)
#: The frames are undistorted (../shared/data/README.md), as pycolmap's SIMPLE_PINHOLE has them. The
#: default SIMPLE_RADIAL self-calibrates a lens first: on these frames it finds lambda = +0.28
#: (-243 px at the corners) with a doubt and removes it before the triplets, which cost the
#: every-2nd-frame run 0.45 against 0.24 deg with the intrinsics and 3 of 9 frames without (by hand).
CAMERA_MODEL = "SIMPLE_PINHOLE"
KNOWN = dict(known_focal=F_TRUE, principal_point=PP_TRUE)
#: (method, intrinsics, COLMAP's incremental mapping withheld): the last is what the model from
#: the chained triplets (sfm/chain.py) gives where the mapper finds none, on the same frames.
RUNS = (("threeview sfm, known intrinsics", KNOWN, False), ("threeview sfm, unknown intrinsics", {}, False),
        ("threeview sfm, known intrinsics, the mapper withheld (the chain's model)", KNOWN, True))


def _written(frames, folder: Path, convert, suffix: str, params=()) -> list[Path]:
    import cv2

    folder.mkdir()
    out = []
    for p in frames:
        out.append(folder / (p.stem + suffix))
        cv2.imwrite(str(out[-1]), convert(cv2.imread(str(p))), list(params))
    return out


def _decoded(video: Path, frames, folder: Path) -> list[Path]:
    """The video's frames as PNGs named by the frames they were made from (pycolmap's input)."""
    import cv2

    folder.mkdir()
    cap = cv2.VideoCapture(str(video))
    out = []
    for p in frames:
        ok, img = cap.read()
        assert ok, f"{video} ends before {p.name}"
        out.append(folder / (p.stem + ".png"))
        cv2.imwrite(str(out[-1]), img)
    cap.release()
    return out


def variants(frames, mask, work: Path):
    """label -> a function making (threeview's source, the image files for pycolmap, mask,
    name -> frame stem, extra options, whether the source is a video)."""
    import cv2

    folder = lambda name: Path(name).stem  # noqa: E731
    out = {"17 frames": lambda: (frames, frames, mask, folder, {}, False)}
    for k, nth in ((2, "2nd"), (3, "3rd"), (4, "4th")):
        out[f"every {nth} frame"] = lambda k=k: (frames[::k], frames[::k], mask, folder, {}, False)

    def blurred():
        files = _written(frames, work / "blurred", lambda im: cv2.GaussianBlur(im, (0, 0), BLUR_SIGMA), ".png")
        return files, files, mask, folder, {}, False

    def jpeg():
        files = _written(frames, work / "jpeg", lambda im: im, ".jpg", (cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY))
        return files, files, mask, folder, {}, False

    def video(codec, extra=None):
        def make():
            path = work / f"frames_{codec}.avi"
            if not path.exists():
                write_video(frames, path, codec)
            decoded = work / f"decoded_{codec}"
            files = sorted(decoded.glob("*.png")) if decoded.exists() else _decoded(path, frames, decoded)
            # Frame k of the video is the k-th of the sorted frames.
            return path, files, mask, lambda n: frames[int(n[5:11])].stem, extra or {}, True
        return make

    def shifted():
        return frames, frames, np.roll(mask, (MASK_SHIFT[1], MASK_SHIFT[0]), axis=(0, 1)), folder, {}, False

    out |= {f"blurred (sigma {BLUR_SIGMA:g} px)": blurred, f"JPEG quality {JPEG_QUALITY}": jpeg, "MJPG video": video("MJPG"),
            "MJPG video, every frame a keyframe": video("MJPG", {"keyframes": False}), "lossless FFV1 video": video("FFV1"),
            f"mask shifted {MASK_SHIFT[0]}, {MASK_SHIFT[1]} px": shifted}
    return out


def unregistered(res) -> list[str]:
    entries = res.report.get("frames", res.report["images"])
    return [f"{e['name']}: {e['not_registered_because']}" for e in entries if not e["registered"]]


def main():
    started_at = commit()
    args = sys.argv[1:]
    write = "--write" in args
    args = [a for a in args if a != "--write"]
    chosen = None
    if "--variants" in args:
        k = args.index("--variants")
        chosen = args[k + 1].split(",")
        del args[k:k + 2]
    root = (Path(args[0]) if args else ROOT.parent / "shared" / "data") / "endoscopy-sinus"
    ref = reference(root / "reference_poses.txt")
    frames, mask = prepared(root)
    rows, notes = [], []
    with tempfile.TemporaryDirectory(prefix="bench-hard-") as tmp:
        work = Path(tmp)
        for n, (label, make) in enumerate(variants(frames, mask, work).items()):
            if chosen is not None and label not in chosen:
                continue
            source, files, vmask, stem_of, extra, is_video = make()
            common = dict(clahe=True, mask=vmask, sequence=not is_video, camera="single", camera_model=CAMERA_MODEL, verbose=False,
                          **extra)
            for r, (method, intrinsics, withheld) in enumerate(RUNS):
                t0 = time.perf_counter()
                with mock.patch.object(colmap_io, "map_incremental", lambda *a, **k: (None, False)) if withheld else nullcontext():
                    res = sfm(source, work / f"run{n}_{r}", SfmOptions(**common, **intrinsics))
                dt = time.perf_counter() - t0
                reg, rot, traj = score(res.model, ref, stem_of)
                mapped = [f for f in res.mapped_focal_lengths() if f is not None]
                focal = f"{np.median(mapped):.0f} px{' (held)' if intrinsics else ''}" if mapped else "-"
                rows.append(f"| {label} | {method} | {reg}/{len(files)} | {rot:.3f} deg | {traj:.2f} % | {focal} | {dt:.0f} s |")
                notes += [f"- {label}, {method}: {why}" for why in unregistered(res)]
                if not intrinsics:
                    notes.append(f"- {label}, {method}: {res.calibrations[0].statement}")
            (work / f"pycolmap{n}").mkdir()
            (reg, rot, traj), dt = run_pycolmap(files, vmask, ref, work / f"pycolmap{n}")
            rows.append(f"| {label} | pycolmap incremental, known intrinsics | {reg}/{len(files)} | {rot:.3f} deg | {traj:.2f} % | "
                        f"{F_TRUE:.0f} px (held) | {dt:.0f} s |")
            print("\n".join(rows[-len(RUNS) - 1:]), flush=True)
    table = ["| frames | method | registered | median rotation error (consecutive) | trajectory error (% of path) | focal length | "
             "wall time |",
             "|---|---|---|---|---|---|---|", *rows, "", "Frames not registered, and what the reports say about an unknown focal length:",
             "", *notes]
    print("\n".join(table))
    if write:
        begin, end = "<!-- eval_sfm_hard: begin -->", "<!-- eval_sfm_hard: end -->"
        stamp = (f"Written by `bench/eval_sfm_hard.py` on {datetime.date.today().isoformat()}, run at commit {started_at}, "
                 f"{os.cpu_count()} cores (shared).")
        replace_section(DOC, begin, end, "\n".join([begin, stamp, "", *table, end]))


if __name__ == "__main__":
    main()
