"""What an ``sfm`` run writes: the JSON report, the focal-estimate plot, the PLY and HTML of
the mapped model, the outputs the next tools read (nerfstudio's transforms.json, COLMAP's
dense workspace), and for a video the camera trajectory in TUM format."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..consumers import write_dense, write_transforms
from ..export import atomic_write_text, from_colmap_pixels, write_json, write_ply

#: Error bars of the focal-estimate plot end at a factor e^2 (~7): wider ones (singular
#: covariances) would not fit a log axis.
PLOT_SD_CAP = 2.0


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(qx, qy, qz, qw) of a rotation matrix (Shepperd's method, qw >= 0)."""
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    else:
        k = int(np.argmax(np.diag(R)))
        i, j = (k + 1) % 3, (k + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[k, k] - R[i, i] - R[j, j])
        q = np.zeros(4)
        q[k] = 0.25 * s
        q[i] = (R[i, k] + R[k, i]) / s
        q[j] = (R[j, k] + R[k, j]) / s
        q[3] = (R[j, i] - R[i, j]) / s
    return q if q[3] >= 0 else -q


def write_tum(path: Path, timestamps, poses) -> Path:
    """TUM RGB-D trajectory: ``timestamp tx ty tz qx qy qz qw`` per line, the camera-to-world
    pose of each registered frame. ``poses``: (R, t) cam_from_world."""
    lines = ["# timestamp tx ty tz qx qy qz qw (camera-to-world; threeview sfm)"]
    for ts, (R, t) in zip(timestamps, poses):
        Rw = R.T
        c = -Rw @ t
        q = rotation_to_quaternion(Rw)
        lines.append(f"{ts:.6f} " + " ".join(f"{v:.9f}" for v in (*c, *q)))
    atomic_write_text(Path(path), "\n".join(lines) + "\n")
    return Path(path)


#: Images named on the focal plot's axis at most (beyond, every k-th).
LABELLED_IMAGES = 60


def plot_focal_estimates(path: Path, names, calibrations, truth=None) -> Path:
    """Each image's focal estimates across its triplets (dots, error bars: one standard
    deviation; hollow: not used), the combined value and its band, the images' own prior (EXIF,
    dashed) where they carry one, and the truth if given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from matplotlib.collections import PolyCollection

    # Wide enough for a name per image up to LABELLED_IMAGES, no wider: a thousand images' plot
    # stays a readable size, with every k-th image named.
    fig, ax = plt.subplots(figsize=(min(max(6.0, 0.45 * len(names) + 2), 0.45 * LABELLED_IMAGES + 2), 4.2))
    points = {}  # (reliable, used) -> x, f, lower and upper error bars
    for cal in calibrations:
        for n, e in enumerate(cal.estimates):
            # Per image: its estimates side by side; one camera: each at its triplet's middle image.
            x = cal.images[0] + 0.1 * ((n % 5) - 2) if len(cal.images) == 1 else float(np.mean(e.views))
            # One log-normal standard deviation either side, drawn up to a factor e^PLOT_SD_CAP.
            f, sd = e.focal_length, min(e.rel_std, PLOT_SD_CAP) if np.isfinite(e.rel_std) else PLOT_SD_CAP
            points.setdefault((e.reliable, e.used), []).append((x, f, f * (1 - np.exp(-sd)), f * (np.exp(sd) - 1)))
    for (reliable, used), rows in points.items():  # one call per style: one per estimate is slow at thousands
        x, f, lower, upper = np.array(rows).T
        colour = "tab:blue" if reliable else "tab:orange"
        ax.errorbar(x, f, yerr=[lower, upper], fmt="o", ms=4, color=colour, mfc=colour if used else "none", lw=0.8, capsize=2, ls="none")
    for determined, colour in ((True, "k"), (False, "tab:red")):
        cals = [c for c in calibrations if c.focal_length is not None and c.determined == determined]
        if not cals:
            continue
        lo, hi = np.array([min(c.images) - 0.4 for c in cals]), np.array([max(c.images) + 0.4 for c in cals])
        f = np.array([c.focal_length for c in cals])
        sd = np.minimum([c.rel_std for c in cals], PLOT_SD_CAP)
        ax.hlines(f, lo, hi, color=colour, lw=1.5)
        bands = [[(a, y0), (b, y0), (b, y1), (a, y1)] for a, b, y0, y1 in zip(lo, hi, f * np.exp(-sd), f * np.exp(sd))]
        ax.add_collection(PolyCollection(bands, facecolors=colour, edgecolors="none", alpha=0.12))
    ax.autoscale_view()
    carried = [c for c in calibrations if c.image_prior is not None]
    for k, c in enumerate(carried):
        ax.hlines(c.image_prior, min(c.images) - 0.4, max(c.images) + 0.4, color="tab:purple", lw=1.2, ls="--",
                  label=c.image_prior_source if k == 0 else None)
    if truth is not None:
        ax.plot(range(len(truth)), truth, "g_", ms=18, mew=2, label="truth")
    if truth is not None or carried:
        ax.legend(loc="best", fontsize=7)
    stride = -(-len(names) // LABELLED_IMAGES)
    ax.set_xticks(range(0, len(names), stride))
    ax.set_xticklabels(names[::stride], rotation=60, ha="right", fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("focal length (px)")
    ax.set_title("focal estimates per triplet (blue: reliable triplet, orange: not; hollow: not used)\n"
                 "line and band: combined +- 1 sd (black: determined, red: not)", fontsize=8)
    return _save_figure(fig, path)


def _save_figure(fig, path) -> Path:
    """``fig`` written to ``path`` whole (through a partial file beside it), then closed."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path


def plot_zoom(path: Path, zoom, report: dict) -> Path:
    """A video's focal length against the frame index (``--camera zoom``): the smooth fit and its
    band (one standard deviation; darker where the frame's focal length is determined), the
    keyframes' own estimates (error bars: one standard deviation; hollow: dropped as outliers),
    the mapped focal lengths, and the zoom segments shaded. ``report``: the run's "zoom" entry."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = np.array([e["frame"] for e in report["frames"]])
    focal = np.array([e["focal_length"] for e in report["frames"]])
    sd = np.minimum([e["rel_std"] for e in report["frames"]], PLOT_SD_CAP)
    determined = np.array([e["determined"] for e in report["frames"]])
    fig, ax = plt.subplots(figsize=(9, 4.2))
    for seg in report["segments"]:
        ax.axvspan(seg["first_frame"], seg["last_frame"], color="tab:olive", alpha=0.12, lw=0)
    ax.fill_between(frames, focal * np.exp(-sd), focal * np.exp(sd), color="tab:blue", alpha=0.15, lw=0, label="fit +- 1 sd")
    ax.fill_between(frames, focal * np.exp(-sd), focal * np.exp(sd), where=determined, color="tab:blue", alpha=0.3, lw=0,
                    label="determined")
    ax.plot(frames, focal, color="tab:blue", lw=1.2, label="smooth fit")
    for used in (True, False):
        est = [e for e in report["keyframe_estimates"] if e["used"] == used]
        if est:
            f = np.array([e["focal_length"] for e in est])
            s = np.minimum([e["rel_std"] for e in est], PLOT_SD_CAP)
            ax.errorbar([e["frame"] for e in est], f, yerr=[f * (1 - np.exp(-s)), f * (np.exp(s) - 1)], fmt="o", ms=3.5, lw=0.7,
                        capsize=1.5, color="k", mfc="k" if used else "none", label="keyframe estimates" + ("" if used else ", dropped"))
    mapped = [(e["frame"], e["mapped_focal_length"]) for e in report["frames"] if e.get("mapped_focal_length") is not None]
    if mapped and report["zooms"]:
        ax.plot(*zip(*mapped), ".", ms=2, color="tab:red", label="mapped")
    ax.set_yscale("log")
    ax.set_xlabel("frame")
    ax.set_ylabel("focal length (px)")
    ax.set_title(report["statement"], fontsize=7, wrap=True)
    ax.legend(loc="best", fontsize=7)
    return _save_figure(fig, path)


def write_model_outputs(out: Path, model, names, image_sizes) -> list[Path]:
    """points.ply and reconstruction.html of a pycolmap.Reconstruction (each camera named with
    its COLMAP model and params: the lens's distortion with the focal length)."""
    from ..cameras import Camera
    from ..plots import write_html

    xyz = np.array([p.xyz for p in model.points3D.values()]).reshape(-1, 3)
    rgb = np.array([p.color for p in model.points3D.values()], np.uint8).reshape(-1, 3)
    files = [write_ply(out / "points.ply", xyz, rgb)]
    by_name = {im.name: im for im in model.images.values() if im.has_pose}
    cams, sizes, models = [], [], []
    for name, size in zip(names, image_sizes):
        if name in by_name:
            im = by_name[name]
            pose = im.cam_from_world()
            cam = model.cameras[im.camera_id]
            pp = from_colmap_pixels([cam.principal_point_x, cam.principal_point_y])
            cams.append(Camera(float(cam.mean_focal_length()), pp, pose.rotation.matrix(), np.asarray(pose.translation)))
            sizes.append(size)
            models.append((cam.model.name, [float(v) for v in cam.params]))
    if cams:
        files.append(write_html(out / "reconstruction.html", xyz, rgb, cams, sizes, title="threeview sfm", models=models))
    return files


def write_next_tools(stage, model, out: Path, image_dir: Path, undistort: bool, expect_colmap) -> list[Path]:
    """nerfstudio's transforms.json (and its sparse_pc.ply) beside the COLMAP model ``out/colmap``
    (written before), and with ``undistort`` COLMAP's dense workspace ``out/dense/`` (a stage of
    its own: it costs time and disk, docs/sfm.md), whose model is read back at the commit as
    ``colmap/`` is."""
    files = write_transforms(model, out, image_dir)
    if undistort:
        dense, written = stage("undistorted images (pycolmap)", write_dense, out / "colmap", image_dir, out / "dense")
        for relative in ("dense/sparse", "dense/sparse/0"):
            expect_colmap(relative, dense)
        files += written
    return files


def _plain(obj):
    """The report with numpy scalars and arrays as plain Python values (for JSON)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_report(path: Path, report: dict) -> Path:
    return write_json(Path(path), _plain(report))
