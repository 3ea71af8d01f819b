"""A reconstruction as files and as a summary: ``reconstruction.json`` (``to_json``), the PLY
point clouds and COLMAP models (``write_outputs``), with the plots every output of
``threeview reconstruct`` (``write_reconstruction``), and the short machine-readable summary of a
run (``summary``) that ``threeview reconstruct --json`` prints."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .cameras import Camera, two_view
from .errors import ThreeViewError
from .export import to_colmap_pixels, write_colmap, write_json, write_ply
from .lens import colmap_params
from .points import SOURCE_NAMES
from .refine import to_pycolmap


def _cameras_json(cameras, sizes, models) -> list[dict]:
    return [{"focal_length": float(c.focal_length), "principal_point": [float(v) for v in c.principal_point],
             "cam_from_world_R": c.R.tolist(), "cam_from_world_t": c.t.tolist(), "centre": c.centre.tolist(),
             "image_size": list(sizes[k]), "camera_model": model, "params": params}
            for k, (c, (model, params)) in enumerate(zip(cameras, models))]


def initial_models(rec) -> list[tuple[str, list[float]]]:
    """The initial cameras as COLMAP cameras of the reconstruction's model: (name, params in
    COLMAP's order and pixels), the first radial term the lens's start (``refine.to_pycolmap``)."""
    def params(c):
        k1 = 0.0 if rec.lens is None else rec.lens.k1(c.focal_length)
        return colmap_params(rec.camera_model, c.focal_length, to_colmap_pixels(c.principal_point), k1)

    return [(rec.camera_model, params(c)) for c in rec.points.cameras]


def _final_models(rec) -> list[tuple[str, list[float]]]:
    return initial_models(rec) if rec.refinement is None else rec.refinement.camera_models


def _finite_or_none(x: float):
    return float(x) if np.isfinite(x) else None


def to_json(rec) -> dict:
    """The whole report of a ``pipeline.Reconstruction``: cameras, pairs, diagnostics, timings."""
    cams = rec.cameras
    ok = rec.points.converged
    out = {
        "images": rec.names,
        "convention": "cam_from_world: X_cam = R X_world + t; camera 0 is the world frame, |C1 - C0| = 1; pixel centres at integers "
                      "(a camera's params: COLMAP's, in its order and pixels, the first pixel's centre at 0.5)",
        "camera_model": rec.camera_model,
        "lens": None if rec.lens is None else rec.lens.report(rec.names),
        "initial": {
            "cameras": _cameras_json(cams.cameras, rec.image_sizes, initial_models(rec)),
            "points": {SOURCE_NAMES[k]: int(np.sum(rec.points.source[ok] == k)) for k in SOURCE_NAMES}
            | {"median_error_px": _finite_or_none(np.median(rec.points.error_px[ok])) if ok.any() else None,
               "mirrored": bool(rec.points.mirrored), "inconsistent_tracks": int(rec.points.inconsistent_tracks)},
        },
        "pairs": [{"pair": list(r.pair), "matches": r.matches, "inliers": r.inliers, "mean_sampson_px": r.mean_sampson_px,
                   "F": r.F.tolist(), "two_view": r.two_view} for r in rec.pairs],
        "diagnostics": {"focal_condition": _finite_or_none(cams.focal.condition),
                        "hessian_eigenvalues": [float(v) for v in cams.focal.hessian_eigenvalues],
                        "weakest_camera": int(cams.focal.weakest_camera),
                        "min_centre_angle_deg": float(cams.min_centre_angle_deg), "motion_sweeps": int(cams.motion.iterations),
                        "initial_reliable": bool(rec.initial_reliable), "warnings": list(cams.warnings), "notes": list(rec.notes)},
        "stage_seconds": rec.stage_seconds,
    }
    r = rec.refinement
    if r is not None:
        out["refined"] = {
            "cameras": _cameras_json(r.cameras, rec.image_sizes, r.camera_models),
            "points": int(r.kept.sum()),
            "reprojection_rms_px": {"before": r.initial_rms_px, "after": r.final_rms_px},
            "median_error_px": {"before": float(np.median(r.errors_before_px)), "after": float(np.median(r.errors_after_px))},
            "iterations": r.iterations, "termination": r.termination, "outlier_observations_removed": r.outliers_removed,
            # Three digits: the covariance's last bits depend on Ceres's thread count.
            "focal_std": None if r.focal_std is None else [float(f"{v:.3g}") if np.isfinite(v) else None for v in r.focal_std],
            "kept_initial": bool(r.kept_initial), "seconds": r.seconds, "warnings": list(r.warnings),
        }
    return out


def reliable(rec) -> bool:
    """The initialisation is reliable by its diagnostics and bundle adjustment did not diverge."""
    return bool(rec.initial_reliable) and (rec.refinement is None or not rec.refinement.kept_initial)


def summary(rec, *, files=(), out=None) -> dict:
    """The few numbers a script needs from a run (``threeview reconstruct --json``)."""
    final = rec.refinement.cameras if rec.refinement is not None else rec.points.cameras
    result = {
        "images": rec.names,
        "reliable": reliable(rec),
        "unreliable_because": list(rec.unreliable_reasons),
        "warnings": [] if rec.refinement is None else list(rec.refinement.warnings),
        "focal_lengths": [float(c.focal_length) for c in final],
        "initial_focal_lengths": [float(c.focal_length) for c in rec.points.cameras],
        "camera_model": rec.camera_model,
        "camera_params": [params for _, params in _final_models(rec)],
        "points": int(rec.refinement.kept.sum()) if rec.refinement is not None else int(rec.points.converged.sum()),
        "pairs": [{"pair": list(r.pair), "matches": r.matches, "inliers": r.inliers} for r in rec.pairs],
        "output": None if out is None else str(out),
        "files": [str(f) for f in files],
    }
    if rec.refinement is not None:
        r = rec.refinement
        result["reprojection_rms_px"] = {"before": _finite_or_none(r.initial_rms_px), "after": _finite_or_none(r.final_rms_px)}
    return result


def write_outputs(rec, out: Path, *, colmap: bool = True, stage=None, verify=None) -> list[Path]:
    """reconstruction.json; points_initial.ply and (after refinement) points.ply; the COLMAP
    models colmap/initial and colmap/refined (binary) and their text twins (``*-text``).
    ``stage``: a ``pipeline.Stages`` that reports each file as it is written; ``verify``:
    called with (relative folder, pycolmap model) of each COLMAP model written
    (``OutputFolder.expect_colmap``)."""
    from contextlib import nullcontext

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    step = stage or (lambda name: nullcontext())
    with step("writing reconstruction.json"):
        files = [write_json(out / "reconstruction.json", to_json(rec))]
    cloud = rec.points
    ok = cloud.converged
    with step("writing the point clouds (PLY)"):
        files.append(write_ply(out / "points_initial.ply", np.where(ok[:, None], cloud.xyz, np.nan), cloud.colors))
        if rec.refinement is not None:
            files.append(write_ply(out / "points.ply", rec.refinement.xyz, cloud.colors))
    if colmap:
        initial, _ = to_pycolmap(cloud, rec.keypoints, rec.image_sizes, camera_model=rec.camera_model, lens=rec.lens, names=rec.names)
        models = [("initial", initial)] + ([("refined", rec.refinement.reconstruction)] if rec.refinement is not None else [])
        for name, model in models:
            with step(f"writing the COLMAP model colmap/{name}"):
                for relative, text in ((f"colmap/{name}", False), (f"colmap/{name}-text", True)):
                    files.append(write_colmap(model, out / relative, text=text))
                    if verify is not None:
                        verify(relative, model)
    return files


def write_reconstruction(rec, images, folder, stage, *, compare_two_view: bool = False) -> None:
    """Every output of ``threeview reconstruct`` into ``folder`` (an ``outputs.OutputFolder``
    being filled), one progress line each (``stage``: a ``pipeline.Stages``, or any callable
    giving a context manager per message)."""
    from . import plots

    out = folder.path
    write_outputs(rec, out, stage=stage, verify=folder.expect_colmap)
    with stage("plotting matches.png, points_initial.png"):
        plots.plot_matches(images, rec, out / "matches.png")
        plots.plot_points(rec.points, rec.points.cameras, out / "points_initial.png")
    if rec.refinement is not None:
        with stage("plotting refinement.png, writing reconstruction.html"):
            plots.plot_refinement(rec, out / "refinement.png")
            plots.write_html(out / "reconstruction.html", rec.refinement.xyz, rec.points.colors, rec.refinement.cameras, rec.image_sizes,
                             models=rec.refinement.camera_models)
    else:
        with stage("writing reconstruction.html"):
            ok = rec.points.converged
            plots.write_html(out / "reconstruction.html", np.where(ok[:, None], rec.points.xyz, np.nan),
                             rec.points.colors, rec.points.cameras, rec.image_sizes, models=initial_models(rec))
    if compare_two_view:
        with stage("plotting two_view.png"):
            plot_two_view_comparison(rec, out / "two_view.png")


def plot_two_view_comparison(rec, path: Path) -> Path:
    """Each pair reconstructed alone (two-view self-calibration), as in the paper's Fig. 12(b)-(d)."""
    from . import plots
    from .points import triangulate

    panels = []
    pp = [c.principal_point for c in rec.cameras.cameras]
    for r in rec.pairs:
        i, j = r.pair
        p, q = rec.initial_keypoints[i][r.inlier_matches[:, 0]], rec.initial_keypoints[j][r.inlier_matches[:, 1]]
        try:
            tv = two_view(r.F, p, q, principal_points=[pp[i], pp[j]], f0=rec.cameras.f0, cameras=(i, j))
        except ThreeViewError as exc:
            panels.append(((i, j), None, None, f"two-view fails: {exc}"))
            continue
        ci = Camera(tv.focal_lengths[0], pp[i], np.eye(3), np.zeros(3))
        cj = Camera(tv.focal_lengths[1], pp[j], tv.R, tv.t)
        obs = np.full((len(p), 3, 2), np.nan)
        obs[:, 0], obs[:, 1] = p, q
        cloud = triangulate((ci, cj, ci), obs)
        panels.append(((i, j), cloud.xyz[cloud.converged], (ci, cj), f"f{i}={tv.focal_lengths[0]:.0f}, f{j}={tv.focal_lengths[1]:.0f}, "
                       f"{int(cloud.converged.sum())} points"))
    return plots.plot_two_view(panels, path)
