"""threeview sfm on Strecha scenes as unordered photo sets (one camera per image, no prior,
features at 1536 px), beside pycolmap on the same images in the same run, against the
ground-truth cameras; writes its table into docs/sfm.md (date, commit).

  threeview sfm           threeview.sfm.sfm: SIFT (OpenCV, 1536 px), exhaustive matching,
                          robust F, triplet initialisations, self-calibration, then pycolmap
                          incremental mapping seeded with the self-calibrated focal lengths
  pycolmap incremental    extract_features (max_image_size 1536, SIMPLE_PINHOLE per image, no
                          EXIF: COLMAP's default focal guess 1.2 x image size),
                          match_exhaustive, incremental_mapping
  pycolmap VGC + global   calibrate_view_graph then global_mapping on pycolmap's own database

Calibration alone (before mapping): threeview's self-calibration, and
pycolmap.calibrate_view_graph on threeview's database (the same F's).

Errors: focal |f - f_true| / f_true per registered image (median); rotation: the angle of
R_j R_i^T against the truth over every pair of registered images (median).

  threeview sfm, global   (--with-global) the same with --mapper global (pycolmap's GLOMAP)

Run: nice -n 10 .venv/bin/python bench/bench_sfm_strecha.py [--scenes fountain-P11,...] [--with-global] [--keep DIR] [DATA_DIR]
(--keep: threeview's runs are kept in DIR/SCENE, for bench/eval_sfm_intrinsics.py --keep DIR.)
"""

from __future__ import annotations

import datetime
import os
import shutil
import sys
import tempfile
import time
from itertools import combinations
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import commit, replace_section  # noqa: E402

from threeview.datasets import read_strecha_camera  # noqa: E402
from threeview.sfm import SfmOptions, sfm  # noqa: E402
from threeview.synthetic import rotation_angle_deg  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "sfm.md"


def errors(names, focal, rotations, truth):
    """Median focal error (%) and median pairwise rotation error (deg) of the registered images."""
    reg = [n for n in names if n in focal]
    ferr = [abs(focal[n] / truth[n].K[0, 0] - 1) * 100 for n in reg]
    rerr = [rotation_angle_deg(rotations[b] @ rotations[a].T, truth[b].R @ truth[a].R.T) for a, b in combinations(reg, 2)]
    return len(reg), float(np.median(ferr)) if ferr else float("nan"), float(np.median(rerr)) if rerr else float("nan")


def model_cameras(model):
    focal, rot = {}, {}
    for im in model.images.values():
        if im.has_pose:
            focal[im.name] = float(model.cameras[im.camera_id].params[0])
            rot[im.name] = im.cam_from_world().rotation.matrix()
    return focal, rot


def run_threeview(image_dir, names, truth, work, mapper="incremental"):
    t0 = time.perf_counter()
    res = sfm(image_dir, work, SfmOptions(mapper=mapper, verbose=False), overwrite=True)  # a --keep folder of an earlier run
    total = time.perf_counter() - t0
    focal, rot = model_cameras(res.model) if res.model is not None else ({}, {})
    cal = {res.names[c.images[0]]: c for c in res.calibrations}
    cal_err = [abs(cal[n].focal_length / truth[n].K[0, 0] - 1) * 100 for n in names if cal[n].focal_length is not None]
    determined = sum(c.determined for c in res.calibrations)
    return errors(names, focal, rot, truth), total, res.stage_seconds, (float(np.median(cal_err)), determined, len(res.triplets),
                                                                        sum(t.reliable for t in res.triplets)), work / "database.db"


def pycolmap_vgc_focals(database: Path, names, truth):
    """calibrate_view_graph on a copy of threeview's database with the focal priors removed:
    median focal error (%) and whether it succeeded."""
    import pycolmap

    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "database.db"
        shutil.copy(database, copy)
        db = pycolmap.Database.open(str(copy))
        try:  # no priors: the view-graph calibration starts from COLMAP's default guess
            for cam in db.read_all_cameras():
                cam.params = [1.2 * max(cam.width, cam.height), *list(cam.params)[1:]]
                cam.has_prior_focal_length = False
                db.update_camera(cam)
        finally:
            db.close()
        ok = pycolmap.calibrate_view_graph(str(copy), pycolmap.ViewGraphCalibrationOptions())
        db = pycolmap.Database.open(str(copy))
        try:
            cams = {c.camera_id: c for c in db.read_all_cameras()}
            f = {im.name: float(cams[im.camera_id].params[0]) for im in db.read_all_images()}
        finally:
            db.close()
    err = [abs(f[n] / truth[n].K[0, 0] - 1) * 100 for n in names]
    return float(np.median(err)), bool(ok)


def pycolmap_database(image_dir, names, db: Path, camera_model: str = "SIMPLE_PINHOLE") -> dict[str, float]:
    """pycolmap's features (max_image_size 1536, one ``camera_model`` camera per image; an image
    without EXIF gets COLMAP's default focal guess, 1.2 x its size) and exhaustive matches in
    ``db``: the seconds of each."""
    import pycolmap

    times = {}
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = camera_model
    ext = pycolmap.FeatureExtractionOptions()
    ext.max_image_size = 1536
    t0 = time.perf_counter()
    pycolmap.extract_features(db, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.PER_IMAGE, reader_options=reader,
                              extraction_options=ext, device=pycolmap.Device.cpu)
    times["extract"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
    times["match"] = time.perf_counter() - t0
    return times


def pycolmap_incremental(db: Path, image_dir, out: Path):
    """pycolmap's incremental mapping of ``db`` (one model, seed 0) into ``out``: the largest
    model (None if none) and the seconds it took."""
    import pycolmap

    opts = pycolmap.IncrementalPipelineOptions()
    opts.multiple_models = False
    opts.random_seed = 0
    out.mkdir()
    t0 = time.perf_counter()
    recs = pycolmap.incremental_mapping(db, image_dir, out, opts)
    return (max(recs.values(), key=lambda r: r.num_reg_images()) if recs else None), time.perf_counter() - t0


def run_pycolmap(image_dir, names, truth, work):
    import pycolmap

    db = work / "colmap.db"
    times = pycolmap_database(image_dir, names, db)
    model, times["incremental mapping"] = pycolmap_incremental(db, image_dir, work / "inc")
    inc = errors(names, *model_cameras(model), truth) if model is not None else (0, np.nan, np.nan)
    gdb = work / "colmap-global.db"
    shutil.copy(db, gdb)
    (work / "glob").mkdir()
    t0 = time.perf_counter()
    pycolmap.calibrate_view_graph(str(gdb), pycolmap.ViewGraphCalibrationOptions())
    grecs = pycolmap.global_mapping(gdb, image_dir, work / "glob", pycolmap.GlobalPipelineOptions())
    times["VGC + global mapping"] = time.perf_counter() - t0
    glob = errors(names, *model_cameras(max(grecs.values(), key=lambda r: r.num_reg_images())), truth) if grecs else (0, np.nan, np.nan)
    return inc, glob, times


def replace_doc_block(script: str, lines, provenance: str) -> None:
    """Put ``lines`` between the markers of ``script`` in docs/sfm.md, stamped with the date and
    ``provenance`` (the commit the run started at: the code it imported)."""
    begin, end = f"<!-- {script}: begin -->", f"<!-- {script}: end -->"
    stamp = f"Written by `bench/{script}.py` on {datetime.date.today().isoformat()}, {provenance}, {os.cpu_count()} cores (shared)."
    replace_section(DOC, begin, end, "\n".join([begin, stamp, "", *lines, end]))


def scenes_and_keep(args: list[str]) -> tuple[list[str], Path | None, Path]:
    """``--scenes a,b`` (default fountain-P11), ``--keep DIR`` and the data folder (default
    ../shared/data) of a command line without its other flags."""
    scenes, keep, args = ["fountain-P11"], None, list(args)
    for flag in ("--scenes", "--keep"):
        if flag in args:
            k = args.index(flag)
            if flag == "--scenes":
                scenes = args[k + 1].split(",")
            else:
                keep = Path(args[k + 1])
            del args[k:k + 2]
    return scenes, keep, Path(args[0]) if args else ROOT.parent / "shared" / "data"


def _kept_rows(scenes, header):
    """The rows of the table under ``header`` in the current block for scenes not rerun now."""
    text = DOC.read_text() if DOC.exists() else ""
    begin, end = "<!-- bench_sfm_strecha: begin -->", "<!-- bench_sfm_strecha: end -->"
    if begin not in text:
        return []
    block = text[text.index(begin):text.index(end)].split("\n")
    start = header.removesuffix(" commit |")
    at = next((k for k, line in enumerate(block) if line.startswith(start)), None)
    if at is None:
        return []
    # Rows written before the commit column carry the commit of the block's stamp.
    stamp = next((line for line in block if line.startswith("Written by")), "")
    old = stamp.split("commit ")[1].split(",")[0] if "commit " in stamp else "unknown"
    columns = header.count("|")
    rows = []
    for line in block[at + 2:]:
        if not line.startswith("| "):
            break
        if line.split("|")[1].strip() not in scenes:
            rows.append(line if line.count("|") == columns else f"{line} {old} |")
    return rows


def write_doc(scenes, rows, calibration_rows):
    """The two tables; rows of scenes not rerun now are kept (each row names its commit)."""
    mapped = "| scene | method | registered | median focal error | median pair rotation error | wall time | commit |"
    calib = "| scene | method | median focal error | notes | commit |"
    table = [mapped, "|---|---|---|---|---|---|---|", *_kept_rows(scenes, mapped), *rows, "",
             "Calibration alone (before mapping), on threeview's view graph:", "",
             calib, "|---|---|---|---|---|", *_kept_rows(scenes, calib), *calibration_rows]
    replace_doc_block("bench_sfm_strecha", table, "each row names the commit it ran at")


def main():
    with_global = "--with-global" in sys.argv
    scenes, keep, root = scenes_and_keep([a for a in sys.argv[1:] if a != "--with-global"])
    rows, cal_rows = [], []
    tag = f" {commit()} |"
    for scene in scenes:
        sdir = root / "strecha" / scene
        names = sorted(p.name for p in (sdir / "images").glob("*.jpg"))
        truth = {n: read_strecha_camera(sdir / "cameras" / f"{n}.camera") for n in names}
        with tempfile.TemporaryDirectory(prefix="bench-sfm-") as tmp:
            work = Path(tmp)
            runs = (keep or work) / scene
            (tv, tv_time, tv_stages, (cal_err, determined, n_trip, n_rel), tv_db) = run_threeview(sdir / "images", names, truth, runs)
            if with_global:
                gl, gl_time, gl_stages, _, _ = run_threeview(sdir / "images", names, truth, work / "threeview-global", mapper="global")
            vgc_err, vgc_ok = pycolmap_vgc_focals(tv_db, names, truth)
            inc, glob, times = run_pycolmap(sdir / "images", names, truth, work)
        n = len(names)
        stages = ", ".join(f"{k} {v:.0f} s" for k, v in tv_stages.items())
        rows.append(f"| {scene} | threeview sfm | {tv[0]}/{n} | {tv[1]:.2f} % | {tv[2]:.3f} deg | {tv_time:.0f} s ({stages}) |")
        if with_global:
            stages = ", ".join(f"{k} {v:.0f} s" for k, v in gl_stages.items())
            rows.append(f"| {scene} | threeview sfm --mapper global | {gl[0]}/{n} | {gl[1]:.2f} % | {gl[2]:.3f} deg | {gl_time:.0f} s ({stages}) |")
        rows.append(f"| {scene} | pycolmap incremental | {inc[0]}/{n} | {inc[1]:.2f} % | {inc[2]:.3f} deg | "
                    f"{times['extract'] + times['match'] + times['incremental mapping']:.0f} s (extract {times['extract']:.0f} s, "
                    f"match {times['match']:.0f} s, mapping {times['incremental mapping']:.0f} s) |")
        rows.append(f"| {scene} | pycolmap VGC + global | {glob[0]}/{n} | {glob[1]:.2f} % | {glob[2]:.3f} deg | "
                    f"{times['extract'] + times['match'] + times['VGC + global mapping']:.0f} s (VGC + global {times['VGC + global mapping']:.0f} s) |")
        cal_rows.append(f"| {scene} | threeview self-calibration | {cal_err:.2f} % | {determined}/{n} cameras determined, "
                        f"{n_rel}/{n_trip} triplets reliable |")
        cal_rows.append(f"| {scene} | pycolmap.calibrate_view_graph (same F's) | {vgc_err:.2f} % | returned {vgc_ok} |")
        new = 4 if with_global else 3
        rows[-new:] = [r + tag for r in rows[-new:]]
        cal_rows[-2:] = [r + tag for r in cal_rows[-2:]]
        print("\n".join(rows[-new:] + cal_rows[-2:]), flush=True)
    write_doc(scenes, rows, cal_rows)
    print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
