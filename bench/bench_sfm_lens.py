"""threeview sfm on images with a known lens (issue 28), beside pycolmap on the same images in
the same run: the Strecha scenes at 1536 px wide and the rendered zoom set, each warped by
COLMAP's SIMPLE_RADIAL lens at known k1 (threeview.warp; written as PNG, lossless, so that the
lens is the only change between the k1 values), against the truth. Prints the table; --write
puts it into docs/lens.md and threeview's figures beside issue 28's targets into
bench/results.json (bench/record.py); --json F saves every measured value.

  threeview sfm             threeview.sfm.sfm(folder, out, SfmOptions(...)), camera_model only
                            when --camera-model is given (so that it runs where no such option exists)
  pycolmap defaults         extract_features (SIMPLE_RADIAL per image, no EXIF: COLMAP's focal
                            guess), match_exhaustive, incremental_mapping (bench_sfm_strecha's run)
  pycolmap, true lens held  pycolmap's database, each camera set to its true lens, mapped with
                            the intrinsics held: the calibrated anchor (time: its mapping alone)

Per run: images registered; focal error |f / f_true - 1| per registered image (median, largest);
|k1 - k1_true| of the mapped cameras ("-": their model has no k1); the angle of R_j R_i^T against
the truth over every pair of registered images (median: needs no alignment of the frames);
the model's mean reprojection error; wall time.

Run: nice -n 10 .venv/bin/python bench/bench_sfm_lens.py [--scenes fountain-P11,Herz-Jesus-P8,castle-P19,zoom]
         [--k1=-0.15,-0.08,0,0.05] [--quick] [--camera-model MODEL] [--write] [--json FILE] [DATA_DIR]
"""

from __future__ import annotations

import argparse
import datetime
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sfm_strecha import errors, model_cameras, pycolmap_database, pycolmap_incremental  # noqa: E402
from eval_sfm_intrinsics import mapped, set_cameras  # noqa: E402
from record import ROOT, Figure, commit, machine, record  # noqa: E402

from threeview.datasets import read_strecha_camera  # noqa: E402
from threeview.export import pycolmap_log_level  # noqa: E402
from threeview.images import read_image  # noqa: E402
from threeview.sfm import SfmOptions, sfm  # noqa: E402
from threeview.sfm.synthetic import zoom_set  # noqa: E402
from threeview.synthetic import TrueCamera  # noqa: E402
from threeview.warp import SimpleRadial, warp  # noqa: E402

DOC = ROOT / "docs" / "lens.md"
SCENES = ("fountain-P11", "Herz-Jesus-P8", "castle-P19", "zoom")
K1 = (-0.15, -0.08, 0.0, 0.05)
QUICK = (("fountain-P11",), (-0.08, 0.0))
STRECHA_WIDTH = 1536
#: The zoom set's views at 640 x 480; k1 = -0.15 folds inside such an image for f < 402 px
#: (|u_d| = 0.994 at the corner), so its widest default views (0.6 x 640) are left out.
ZOOM_VIEWS, ZOOM_SIZE, ZOOM_FOCAL_RANGE = 16, (640, 480), (0.8, 1.8)
#: Where the mapped camera's model keeps k1 among its params.
K1_INDEX = {"SIMPLE_RADIAL": 3, "RADIAL": 3, "OPENCV": 4, "FULL_OPENCV": 4}
METHODS = ("threeview sfm", "pycolmap defaults", "pycolmap, true lens held")


def views(scene: str, data: Path):
    """(name, undistorted image, K, R, t) per view; Strecha's resized to 1536 px wide (K by
    read_strecha_camera's scale, pixel centres at integers as cv2.resize's INTER_AREA)."""
    import cv2

    if scene == "zoom":
        images, cams = zoom_set(ZOOM_VIEWS, ZOOM_SIZE, focal_range=ZOOM_FOCAL_RANGE, seed=0)
        return [(f"view{k:02d}.png", im, c.K, c.R, c.t) for k, (im, c) in enumerate(zip(images, cams))]
    sdir = data / "strecha" / scene
    out = []
    for path in sorted((sdir / "images").glob("*.jpg")):
        img = read_image(path)
        cam = read_strecha_camera(sdir / "cameras" / f"{path.name}.camera", STRECHA_WIDTH / img.shape[1])
        out.append((f"{path.stem}.png", cv2.resize(img, cam.size, interpolation=cv2.INTER_AREA), cam.K, cam.R, cam.t))
    return out


def warped_set(scene_views, k1: float, folder: Path):
    """The views through SIMPLE_RADIAL lenses of k1 (one focal length, the mean of K's fx and
    fy: the warp resamples to square pixels, so the lens is exactly the truth), written into
    ``folder``; the lens and the true camera (K of the lens) per name."""
    import cv2

    folder.mkdir(parents=True)
    lenses, truth = {}, {}
    for name, img, K, R, t in scene_views:
        lens = SimpleRadial((K[0, 0] + K[1, 1]) / 2, tuple(K[:2, 2]), k1)
        cv2.imwrite(str(folder / name), warp(img, K, lens)[0])
        f, (cx, cy) = lens.focal_length, lens.principal_point
        lenses[name], truth[name] = lens, TrueCamera(np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]]), R, t)
    return lenses, truth


def measure(model, seconds: float, names, lenses, truth) -> dict:
    """Every figure of one run's model (None: nothing mapped)."""
    if model is None:
        return {"registered": 0, "total": len(names), "seconds": seconds}
    model.update_point_3d_errors()  # a final bundle adjustment leaves the stored ones stale
    focal, rot = model_cameras(model)
    n_reg, _, rotation = errors(names, focal, rot, truth)
    cams = {im.name: model.cameras[im.camera_id] for im in model.images.values() if im.has_pose}
    return {"registered": n_reg, "total": len(names), "seconds": seconds,
            "models": sorted({c.model.name for c in cams.values()}),
            "focal_error_pct": {n: 100 * abs(f / lenses[n].focal_length - 1) for n, f in focal.items()},
            "k1": {n: float(c.params[K1_INDEX[c.model.name]]) for n, c in cams.items() if c.model.name in K1_INDEX},
            "rotation_error_deg": rotation, "reprojection_error_px": model.compute_mean_reprojection_error()}


def true_lens_held(database: Path, folder: Path, out: Path, lenses):
    """pycolmap's mapping of a copy of ``database`` whose cameras are the true lenses, held."""
    import pycolmap

    out.mkdir()
    held = out / "database.db"
    shutil.copy(database, held)
    db = pycolmap.Database.open(str(held))
    try:
        name_of = {im.camera_id: im.name for im in db.read_all_images()}
    finally:
        db.close()

    def true_camera(cam):
        new = lenses[name_of[cam.camera_id]].pycolmap_camera(cam.width, cam.height)
        new.camera_id, new.has_prior_focal_length = cam.camera_id, True
        return new

    set_cameras(held, true_camera)
    t0 = time.perf_counter()
    model = mapped(held, folder, out / "sparse", hold_intrinsics=True)
    return model, time.perf_counter() - t0


def run(scene_views, k1: float, camera_model: str | None, work: Path) -> dict[str, dict]:
    folder = work / "images"
    lenses, truth = warped_set(scene_views, k1, folder)
    names = sorted(lenses)
    options = SfmOptions(verbose=False, **({"camera_model": camera_model} if camera_model else {}))
    t0 = time.perf_counter()
    res = sfm(folder, work / "threeview", options)
    results = {METHODS[0]: measure(res.model, time.perf_counter() - t0, names, lenses, truth)}
    with pycolmap_log_level(2):
        db = work / "colmap.db"
        times = pycolmap_database(folder, names, db, "SIMPLE_RADIAL")
        model, times["mapping"] = pycolmap_incremental(db, folder, work / "inc")
        results[METHODS[1]] = measure(model, sum(times.values()), names, lenses, truth)
        results[METHODS[2]] = measure(*true_lens_held(db, folder, work / "held", lenses), names, lenses, truth)
    return results


def _stat(values, fmt: str) -> str:
    v = list(values)
    return f"{fmt.format(np.median(v))} / {fmt.format(np.max(v))}" if v else "-"


def row(scene: str, k1: float, method: str, r: dict, tag: str) -> str:
    if not r["registered"]:
        return f"| {scene} | {k1:+.2f} | {method} | | 0/{r['total']} | | | | | {r['seconds']:.0f} s | {tag} |"
    return (f"| {scene} | {k1:+.2f} | {method} | {', '.join(r['models'])} | {r['registered']}/{r['total']} | "
            f"{_stat(r['focal_error_pct'].values(), '{:.2f}')} % | {_stat((abs(v - k1) for v in r['k1'].values()), '{:.4f}')} | "
            f"{r['rotation_error_deg']:.3f} deg | {r['reprojection_error_px']:.3f} px | {r['seconds']:.0f} s | {tag} |")


HEADER = ["| scene | k1 | method | camera model | registered | focal error median / max | abs k1 error median / max | "
          "median pair rotation error | mean reprojection error | wall time | commit |", "|---|---|---|---|---|---|---|---|---|---|---|"]


def kept_rows(done: set[tuple[str, str]]) -> list[str]:
    """The table's rows of (scene, k1) not rerun now, from the page as it is (each names its commit)."""
    text = DOC.read_text() if DOC.exists() else ""
    begin, end = "<!-- generated: bench_sfm_lens -->", "<!-- /generated: bench_sfm_lens -->"
    if begin not in text:
        return []
    block = text[text.index(begin):text.index(end)].splitlines()
    return [line for line in block if line.startswith("| ") and line != HEADER[0]
            and tuple(c.strip() for c in line.split("|")[1:3]) not in done]


def figures(scene: str, k1: float, results: dict[str, dict]) -> list[Figure]:
    """threeview's figures of one warped set beside issue 28's targets."""
    r, anchor = results[METHODS[0]], results[METHODS[2]]
    key = f"lens.{scene}.k1{k1:+.2f}.threeview"
    label = f"threeview sfm, {scene}, k1 = {k1:+.2f}"
    out = [Figure(f"{key}.registered", f"{label}: images registered", r["registered"] / r["total"], "fraction", 1.0, "higher")]
    if r["registered"]:
        ferr = list(r["focal_error_pct"].values())
        out += [Figure(f"{key}.median_focal_error", f"{label}: median focal error", float(np.median(ferr)), "%", 0.3),
                Figure(f"{key}.max_focal_error", f"{label}: largest focal error", float(np.max(ferr)), "%", 1.0)]
        if r["k1"]:
            out.append(Figure(f"{key}.max_k1_error", f"{label}: largest |k1 error|", max(abs(v - k1) for v in r["k1"].values()), "", 0.005))
        if anchor["registered"]:
            out.append(Figure(f"{key}.rotation_vs_anchor", f"{label}: median rotation error / the true lens held's",
                              r["rotation_error_deg"] / anchor["rotation_error_deg"], "x", 1.0))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", nargs="?", type=Path, default=ROOT.parent / "shared" / "data", help="the data folder (../shared/data)")
    ap.add_argument("--scenes", default=",".join(SCENES), help="Strecha scenes and/or 'zoom' (the rendered zoom set)")
    ap.add_argument("--k1", default=",".join(map(str, K1)), help="the lenses' k1, comma-separated (--k1=-0.15,... for a negative first)")
    ap.add_argument("--quick", action="store_true", help=f"{QUICK[0][0]} at k1 = {QUICK[1]} only")
    ap.add_argument("--camera-model", help="threeview sfm's camera_model (COLMAP's name); not given: its default, no option passed")
    ap.add_argument("--write", action="store_true", help="write the table into docs/lens.md and the figures into bench/results.json")
    ap.add_argument("--json", type=Path, help="save every measured value in this file")
    args = ap.parse_args()
    scenes, k1s = QUICK if args.quick else (args.scenes.split(","), [float(v) for v in args.k1.split(",")])
    started_at = commit()
    tag = f"{started_at}" + (f", --camera-model {args.camera_model}" if args.camera_model else "")
    rows, figs, raw = [], [], []
    for scene in scenes:
        scene_views = views(scene, args.data)
        for k1 in k1s:
            with tempfile.TemporaryDirectory(prefix="bench-lens-") as tmp:
                results = run(scene_views, k1, args.camera_model, Path(tmp))
            rows += [row(scene, k1, m, results[m], tag) for m in METHODS]
            figs += figures(scene, k1, results)
            raw.append({"scene": scene, "k1": k1, "results": results})
            print("\n".join(rows[-len(METHODS):]), flush=True)
    done = {(s, f"{k:+.2f}") for s in scenes for k in k1s}
    table = [*HEADER, *kept_rows(done), *rows] if args.write else [*HEADER, *rows]
    print("\n".join(table))
    record("bench_sfm_lens", "bench/bench_sfm_lens.py", figs, "\n".join(table), write=args.write, doc=DOC)
    if args.json:
        args.json.write_text(json.dumps({"date": datetime.date.today().isoformat(), "commit": started_at, "machine": machine(),
                                         "camera_model": args.camera_model, "runs": raw}, indent=1) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
