"""threeview sfm on a rendered zoom set (threeview.sfm.synthetic.zoom_set: the demo's room
corner, N views each with its own focal length in 0.6-1.8 x the image size, every third
fixating the centre, every third moving forward along the previous view's axis), beside pycolmap
incremental (SIMPLE_PINHOLE per image, default focal guess) and pycolmap view-graph calibration
+ global mapping on the same images in the same run. Errors against the true cameras: focal
error per registered view (median and largest), rotation error over every pair of registered
views (median). Writes its table into docs/sfm.md (date, commit).

Run: nice -n 10 .venv/bin/python bench/bench_sfm_zoom.py [--views 32] [--size 640x480]
"""

from __future__ import annotations

import sys
import tempfile
import time
from itertools import combinations
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sfm_strecha import commit, model_cameras, replace_doc_block  # noqa: E402

from threeview.sfm import ImageSet, SfmOptions, sfm  # noqa: E402
from threeview.sfm.synthetic import zoom_set  # noqa: E402
from threeview.synthetic import rotation_angle_deg  # noqa: E402


def errors(names, focal, rot, cams):
    reg = [k for k, n in enumerate(names) if n in focal]
    ferr = [abs(focal[names[k]] / cams[k].focal_length - 1) * 100 for k in reg]
    rerr = [rotation_angle_deg(rot[names[b]] @ rot[names[a]].T, cams[b].R @ cams[a].R.T) for a, b in combinations(reg, 2)]
    if not reg:
        return 0, np.nan, np.nan, np.nan
    return len(reg), float(np.median(ferr)), float(np.max(ferr)), float(np.median(rerr))


def main():
    started_at = commit()
    import cv2
    import pycolmap

    args = sys.argv[1:]
    views = int(args[args.index("--views") + 1]) if "--views" in args else 32
    size = tuple(int(v) for v in args[args.index("--size") + 1].split("x")) if "--size" in args else (640, 480)
    images, cams = zoom_set(views, size, seed=0)
    names = [f"view{k:02d}.png" for k in range(views)]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-zoom-") as tmp:
        work = Path(tmp)
        folder = work / "images"
        folder.mkdir()
        for n, im in zip(names, images):
            cv2.imwrite(str(folder / n), im)
        t0 = time.perf_counter()
        res = sfm(ImageSet(list(images), names, folder), work / "threeview", SfmOptions(max_size=None, verbose=False))
        dt = time.perf_counter() - t0
        tv = errors(names, *model_cameras(res.model), cams) if res.model is not None else (0, np.nan, np.nan, np.nan)
        cal = [abs(c.focal_length / cams[c.images[0]].focal_length - 1) * 100 for c in res.calibrations if c.focal_length is not None]
        determined = sum(c.determined for c in res.calibrations)
        rows.append(f"| threeview sfm | {tv[0]}/{views} | {tv[1]:.2f} % | {tv[2]:.2f} % | {tv[3]:.3f} deg | {dt:.0f} s |")
        rows.append(f"| threeview self-calibration alone | {determined}/{views} determined | {np.median(cal):.2f} % | {np.max(cal):.2f} % | | |")
        db = work / "colmap.db"
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_PINHOLE"
        t0 = time.perf_counter()
        pycolmap.extract_features(db, folder, image_names=names, camera_mode=pycolmap.CameraMode.PER_IMAGE, reader_options=reader,
                                  device=pycolmap.Device.cpu)
        pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
        t_feat = time.perf_counter() - t0
        opts = pycolmap.IncrementalPipelineOptions()
        opts.multiple_models = False
        opts.random_seed = 0
        (work / "inc").mkdir()
        t0 = time.perf_counter()
        recs = pycolmap.incremental_mapping(db, folder, work / "inc", opts)
        dt = time.perf_counter() - t0 + t_feat
        inc = errors(names, *model_cameras(max(recs.values(), key=lambda r: r.num_reg_images())), cams) if recs else (0, np.nan, np.nan, np.nan)
        rows.append(f"| pycolmap incremental | {inc[0]}/{views} | {inc[1]:.2f} % | {inc[2]:.2f} % | {inc[3]:.3f} deg | {dt:.0f} s |")
        (work / "glob").mkdir()
        t0 = time.perf_counter()
        pycolmap.calibrate_view_graph(str(db), pycolmap.ViewGraphCalibrationOptions())
        grecs = pycolmap.global_mapping(db, folder, work / "glob", pycolmap.GlobalPipelineOptions())
        dt = time.perf_counter() - t0 + t_feat
        glob = errors(names, *model_cameras(max(grecs.values(), key=lambda r: r.num_reg_images())), cams) if grecs else (0, np.nan, np.nan, np.nan)
        rows.append(f"| pycolmap VGC + global | {glob[0]}/{views} | {glob[1]:.2f} % | {glob[2]:.2f} % | {glob[3]:.3f} deg | {dt:.0f} s |")
    f = [c.focal_length / max(size) for c in cams]
    table = [f"Rendered zoom set: {views} views at {size[0]} x {size[1]}, focal lengths {min(f):.2f}-{max(f):.2f} x the image size.", "",
             "| method | registered | median focal error | largest focal error | median pair rotation error | wall time |",
             "|---|---|---|---|---|---|", *rows]
    print("\n".join(table))
    replace_doc_block("bench_sfm_zoom", table, f"run at commit {started_at}")


if __name__ == "__main__":
    main()
