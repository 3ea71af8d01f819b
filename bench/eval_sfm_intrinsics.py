"""Why the Strecha rotation errors stay above 0.1 deg: the mapping of threeview's own view graph
(the database `threeview sfm` writes) redone with what each hypothesis changes, against the
ground-truth cameras; writes its table into docs/sfm.md (date, commit).

  principal point at the centre  pycolmap's incremental mapping in `threeview sfm` (SIMPLE_PINHOLE
                                 per image, principal point held at the image centre, focal
                                 refined), before its final principal-point step
  each principal point freed     that model, one more global bundle adjustment with every
                                 image's principal point free as well
  threeview sfm                  its output: the principal point shared by the images of one
                                 size, estimated as one camera's (docs/sfm.md)
  GT intrinsics held             the same database, cameras set to the ground truth (PINHOLE fx, fy,
                                 cx, cy), mapped with the intrinsics held
  GT f and principal point held  SIMPLE_PINHOLE with the ground truth's mean focal length and
                                 principal point (isolates fx != fy)
  filter 2 px                    as threeview sfm, COLMAP's outlier filter at 2 px instead of 4
  Cauchy loss                    threeview sfm's model, one more bundle adjustment under a Cauchy
                                 loss of 1 px (COLMAP's own is the squared error)
  GT f and pp, then focal freed  the 'GT f and principal point held' model, then one bundle
                                 adjustment with each image's focal length free (principal
                                 point held): what one free focal length per image costs even
                                 when the mapping starts at the truth (worst image named)
  GT poses, points only          the GT-intrinsics model moved onto the ground-truth poses
                                 (similarity of the centres), only the points refined: its
                                 mean reprojection error beside the free model's says whether the
                                 ground truth fits the images as well as the mapped poses do

Run: nice -n 10 .venv/bin/python bench/eval_sfm_intrinsics.py [--scenes fountain-P11,...] [--keep DIR] [DATA_DIR]
(--keep: the `threeview sfm` runs are kept there and reused by a later run.)
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sfm_strecha import commit, errors, model_cameras, replace_doc_block, scenes_and_keep  # noqa: E402

from threeview.datasets import read_strecha_camera  # noqa: E402
from threeview.export import from_colmap_pixels, to_colmap_pixels  # noqa: E402
from threeview.sfm import SfmOptions, sfm  # noqa: E402


def set_cameras(database: Path, make) -> None:
    """Replace every camera of the database by ``make(camera)``."""
    import pycolmap

    db = pycolmap.Database.open(str(database))
    try:
        for cam in db.read_all_cameras():
            db.update_camera(make(cam))
    finally:
        db.close()


def gt_camera(truth_of_camera, simple: bool):
    import pycolmap

    def make(cam):
        K = truth_of_camera[cam.camera_id].K
        cx, cy = to_colmap_pixels(K[:2, 2])
        if simple:
            model, params = "SIMPLE_PINHOLE", [(K[0, 0] + K[1, 1]) / 2, cx, cy]
        else:
            model, params = "PINHOLE", [K[0, 0], K[1, 1], cx, cy]
        new = pycolmap.Camera(model=model, width=cam.width, height=cam.height, params=params, camera_id=cam.camera_id)
        new.has_prior_focal_length = True
        return new

    return make


def mapped(database: Path, image_dir: Path, out: Path, *, hold_intrinsics: bool, filter_px: float | None = None):
    import pycolmap

    opts = pycolmap.IncrementalPipelineOptions()
    opts.min_model_size = 3
    opts.multiple_models = False
    opts.random_seed = 0
    opts.ba_refine_focal_length = not hold_intrinsics
    opts.ba_refine_principal_point = False
    opts.ba_refine_extra_params = not hold_intrinsics  # a distorting camera's k held with the rest
    if filter_px is not None:
        opts.mapper.filter_max_reproj_error = filter_px
    out.mkdir(parents=True, exist_ok=True)
    pycolmap.logging.minloglevel = 2
    recs = pycolmap.incremental_mapping(str(database), str(image_dir), str(out), opts)
    return max(recs.values(), key=lambda r: r.num_reg_images()) if recs else None


def with_principal_point_refined(model):
    import pycolmap

    refined = pycolmap.Reconstruction(model)
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = True
    opts.refine_principal_point = True
    pycolmap.bundle_adjustment(refined, opts)
    return refined


def adjusted(model, *, loss: str | None = None):
    """A copy of ``model`` after one global bundle adjustment of the focal lengths, poses and
    points (principal points held), under pycolmap's loss ``loss`` (1 px) if given."""
    import pycolmap

    out = pycolmap.Reconstruction(model)
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length, opts.refine_principal_point = True, False
    if loss is not None:
        opts.ceres.loss_function_type = getattr(pycolmap.LossFunctionType, loss)
        opts.ceres.loss_function_scale = 1.0
    pycolmap.bundle_adjustment(out, opts)
    return out


def worst_focal(model, truth) -> str:
    """The registered image with the largest focal error, and that error."""
    cams = {im.name: model.cameras[im.camera_id].params[0] for im in model.images.values() if im.has_pose}
    name = max(cams, key=lambda n: abs(cams[n] / truth[n].K[0, 0] - 1))
    return f"{name} {100 * (cams[name] / truth[name].K[0, 0] - 1):+.2f} %"


def on_ground_truth_poses(model, truth):
    """The model moved onto the ground-truth poses (a similarity of the camera centres, then the
    GT poses themselves), then only its points refined, intrinsics and poses held."""
    import pycolmap

    on_gt = pycolmap.Reconstruction(model)
    names = [im.name for im in on_gt.images.values() if im.has_pose]
    src = np.array([on_gt.find_image_with_name(n).projection_center() for n in names])
    dst = np.array([-truth[n].R.T @ truth[n].t for n in names])
    ms, md = src.mean(0), dst.mean(0)
    U, S, Vt = np.linalg.svd((dst - md).T @ (src - ms) / len(src))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / ((src - ms) ** 2).sum(1).mean()
    on_gt.transform(pycolmap.Sim3d(s, pycolmap.Rotation3d(R), md - s * R @ ms))
    for n in names:
        im = on_gt.find_image_with_name(n)
        on_gt.frame(im.frame_id).set_cam_from_world(im.camera_id, pycolmap.Rigid3d(pycolmap.Rotation3d(truth[n].R), truth[n].t))
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = opts.refine_principal_point = opts.refine_extra_params = False
    opts.refine_rig_from_world = False
    pycolmap.bundle_adjustment(on_gt, opts)
    return on_gt


def principal_point_error(model, truth) -> float:
    """Median distance (px) of the model's principal points from the ground truth's."""
    d = []
    for im in model.images.values():
        if im.has_pose:
            cam, K = model.cameras[im.camera_id], truth[im.name].K
            d.append(np.hypot(*(from_colmap_pixels([cam.principal_point_x, cam.principal_point_y]) - K[:2, 2])))
    return float(np.median(d))


def main():
    scenes, keep, root = scenes_and_keep(sys.argv[1:])
    rows = ["| scene | mapping | registered | median focal error | largest focal error | median pair rotation error | "
            "median principal point error | mean reprojection error |", "|---|---|---|---|---|---|---|---|"]
    tmp = tempfile.TemporaryDirectory(prefix="eval-sfm-intrinsics-")
    for scene in scenes:
        sdir = root / "strecha" / scene
        names = sorted(p.name for p in (sdir / "images").glob("*.jpg"))
        truth = {n: read_strecha_camera(sdir / "cameras" / f"{n}.camera") for n in names}
        run = (keep or Path(tmp.name)) / scene
        if not (run / "colmap").is_dir():
            sfm(sdir / "images", run, SfmOptions(verbose=False))
        import pycolmap

        base = pycolmap.Reconstruction(str(run / "sparse" / "0"))
        image_of_camera = {im.camera_id: im.name for im in base.images.values()}
        truth_of_camera = {c: truth[n] for c, n in image_of_camera.items()}
        work = Path(tmp.name) / f"{scene}-variants"
        variants = [("principal point at the centre", base),
                    ("each image's principal point freed in a final BA", with_principal_point_refined(base)),
                    ("threeview sfm (shared principal point estimated)", pycolmap.Reconstruction(str(run / "colmap")))]
        for label, simple in (("GT intrinsics held (PINHOLE)", False), ("GT mean f and principal point held", True)):
            db = work / f"{simple}" / "database.db"
            db.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(run / "database.db", db)
            set_cameras(db, gt_camera(truth_of_camera, simple))
            variants.append((label, mapped(db, sdir / "images", db.parent / "sparse", hold_intrinsics=True)))
        gt_model = variants[-2][1]  # PINHOLE
        variants.append(("filter 2 px (principal point at the centre)",
                         mapped(run / "database.db", sdir / "images", work / "filter2", hold_intrinsics=False, filter_px=2.0)))
        variants.append(("Cauchy loss (1 px), one more bundle adjustment", adjusted(variants[2][1], loss="CAUCHY") if variants[2][1] is not None else None))
        variants.append(("GT mean f and principal point held, then each focal length freed", adjusted(variants[4][1]) if variants[4][1] is not None else None))
        variants.append(("GT poses and intrinsics, points only", on_ground_truth_poses(gt_model, truth)))
        for label, model in variants:
            if model is None:
                rows.append(f"| {scene} | {label} | 0/{len(names)} | | | | | |")
                continue
            model.update_point_3d_errors()  # a bundle adjustment leaves the stored ones stale
            n_reg, ferr, rerr = errors(names, *model_cameras(model), truth)
            rows.append(f"| {scene} | {label} | {n_reg}/{len(names)} | {ferr:.2f} % | {worst_focal(model, truth)} | {rerr:.3f} deg | "
                        f"{principal_point_error(model, truth):.1f} px | {model.compute_mean_reprojection_error():.3f} px |")
            print(rows[-1], flush=True)
    replace_doc_block("eval_sfm_intrinsics", rows, f"run at commit {commit()}")
    tmp.cleanup()


if __name__ == "__main__":
    main()
