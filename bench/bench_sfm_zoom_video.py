"""``threeview sfm --camera zoom`` on a rendered zoom video, beside pycolmap on the same frames in
the same run (one camera; one camera per frame, both free; the true per-frame intrinsics held),
and zoom mode on a rendered fixed-focal video beside ``--camera single``, where it must say
that the focal length does not change and map one camera. Writes docs/zoom_video.md.

The videos (``threeview.sfm.synthetic.zoom_video``: a camera walking through a textured room
while its focal length ramps 700 -> 1400 px, holds, ramps back to 900 px; the fixed one at
900 px) are rendered once and cached as lossless FFV1 AVIs under CACHE. Every run maps with
SIMPLE_PINHOLE: the renderer has no lens distortion (the lens stage still runs and reports
what it finds).
pycolmap: SIFT as its defaults, sequential matching of the next 8 frames (threeview's window),
incremental mapping of one model.

Per run: registered frames; per frame the focal error |f / f_true - 1| (median, largest, share
within 1 %); the trajectory error: the RMS of the camera centres after the best similarity onto
the true ones (Umeyama), as % of the true path length; wall time.

Run: nice -n 10 .venv/bin/python bench/bench_sfm_zoom_video.py [--frames 320] [--size 800x600] [--render-only | --fixed-only] [--keep DIR]
(--size: the focal lengths scale with the width, the same fields of view.)
"""

from __future__ import annotations

import datetime
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_sfm_endoscopy import umeyama_rms  # noqa: E402
from record import commit, machine  # noqa: E402

from threeview.export import to_colmap_pixels  # noqa: E402
from threeview.sfm import SfmOptions, sfm  # noqa: E402
from threeview.sfm.inputs import frame_name  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "zoom_video.md"
CACHE = Path("/tmp/threeview-eval-cache/zoom_video")
SIZE = (800, 600)
ZOOM = (700.0, 1400.0, 900.0)
FIXED = (900.0, 900.0, 900.0)
WINDOW = 8  # threeview's VIDEO_WINDOW


def cached_video(name: str, n_frames: int, focal, size) -> tuple[Path, list]:
    """The rendered video (FFV1 AVI, or a PNG folder where OpenCV cannot write FFV1) and its true
    cameras, rendered on the first call."""
    from threeview.sfm.synthetic import write_video, zoom_video, zoom_video_cameras

    key = f"{name}_{n_frames}_{size[0]}x{size[1]}_" + "-".join(f"{f:.0f}" for f in focal)
    CACHE.mkdir(parents=True, exist_ok=True)
    done = CACHE / f"{key}.done"
    if not done.exists():
        frames, _ = zoom_video(n_frames, size, focal=focal)
        done.write_text(str(write_video(frames, CACHE / f"{key}.avi")))
    return Path(done.read_text()), zoom_video_cameras(n_frames, size, focal)


def score(model, cameras, frame_of) -> dict:
    """Registered frames, focal errors and trajectory error of ``model`` against the true
    ``cameras`` (``frame_of``: image name -> frame index)."""
    got = {}
    for im in model.images.values() if model is not None else []:
        if im.has_pose:
            pose = im.cam_from_world()
            R = pose.rotation.matrix()
            got[frame_of(im.name)] = (float(model.cameras[im.camera_id].mean_focal_length()), -R.T @ np.asarray(pose.translation))
    frames = sorted(got)
    if len(frames) < 3:
        return {"registered": len(frames), "focal_median": np.nan, "focal_max": np.nan, "within_1": np.nan, "trajectory": np.nan}
    err = np.array([abs(got[f][0] / cameras[f].K[0, 0] - 1) for f in frames])
    est = np.array([got[f][1] for f in frames])
    true = np.array([cameras[f].centre for f in frames])
    path = float(np.sum(np.linalg.norm(np.diff(np.array([c.centre for c in cameras]), axis=0), axis=1)))
    return {"registered": len(frames), "focal_median": 100 * float(np.median(err)), "focal_max": 100 * float(err.max()),
            "within_1": 100 * float(np.mean(err <= 0.01)), "trajectory": 100 * umeyama_rms(est, true) / path, "errors": dict(zip(frames, err))}


def extract_frames(video: Path, folder: Path) -> int:
    """Every frame of ``video`` as ``frame_name(k)`` PNGs in ``folder`` (threeview's names)."""
    import cv2

    folder.mkdir(parents=True)
    cap, k = cv2.VideoCapture(str(video)), 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        cv2.imwrite(str(folder / frame_name(k)), img)
        k += 1
    cap.release()
    return k


def run_pycolmap(images: Path, work: Path, cameras, mode: str) -> tuple[dict, float]:
    """pycolmap on the frames in ``images``: ``mode`` "single" (one camera, free), "per-frame"
    (one camera per frame, free) or "true" (one per frame, the true intrinsics held)."""
    import pycolmap

    work.mkdir(parents=True)
    db = work / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_PINHOLE"
    t0 = time.perf_counter()
    camera_mode = pycolmap.CameraMode.SINGLE if mode == "single" else pycolmap.CameraMode.PER_IMAGE
    pycolmap.extract_features(db, images, camera_mode=camera_mode, reader_options=reader, device=pycolmap.Device.cpu)
    if mode == "true":
        database = pycolmap.Database.open(str(db))
        for image in database.read_all_images():
            cam = database.read_camera(image.camera_id)
            K = cameras[int(Path(image.name).stem[5:])].K
            cam.params = [K[0, 0], *to_colmap_pixels(K[:2, 2])]
            cam.has_prior_focal_length = True
            database.update_camera(cam)
        database.close()
    pairing = pycolmap.SequentialPairingOptions()
    pairing.overlap = WINDOW
    pycolmap.match_sequential(db, pairing_options=pairing, device=pycolmap.Device.cpu)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.multiple_models = False
    opts.random_seed = 0
    if mode == "true":
        opts.ba_refine_focal_length = False
    (work / "sparse").mkdir()
    models = pycolmap.incremental_mapping(db, images, work / "sparse", opts)
    seconds = time.perf_counter() - t0
    model = max(models.values(), key=lambda m: m.num_reg_images()) if models else None
    return score(model, cameras, lambda n: int(Path(n).stem[5:])), seconds


def run_threeview(video: Path, out: Path, cameras, camera: str):
    t0 = time.perf_counter()
    res = sfm(video, out, SfmOptions(camera=camera, camera_model="SIMPLE_PINHOLE", verbose=False), overwrite=True)
    seconds = time.perf_counter() - t0
    return res, score(res.model, cameras, lambda n: int(Path(n).stem[5:])), seconds


def row(label: str, n_frames: int, s: dict, seconds: float) -> str:
    return (f"| {label} | {s['registered']}/{n_frames} | {s['focal_median']:.2f} % | {s['focal_max']:.2f} % | {s['within_1']:.0f} % | "
            f"{s['trajectory']:.3f} % | {seconds:.0f} s |")


HEADER = ["| run | registered frames | focal error, median | largest | frames within 1 % | trajectory error (% of path) | wall time |",
          "|---|---|---|---|---|---|---|"]


def write_doc(n_frames: int, size, started_at: str, rows, notes, fixed_rows, fixed_notes, pending: list[str]) -> None:
    """docs/zoom_video.md from the runs done so far (``pending``: the runs not yet done)."""
    zoom, fixed = scaled(ZOOM, size), scaled(FIXED, size)
    lines = ["# A zooming video: `threeview sfm --camera zoom` beside pycolmap", "",
             f"Written by `bench/bench_sfm_zoom_video.py` on {datetime.date.today().isoformat()}, run at commit {started_at}, "
             f"{machine()}.", "",
             f"The rendered zoom video (`sfm.synthetic.zoom_video`): {n_frames} frames of {size[0]} x {size[1]}, lossless FFV1, a "
             f"camera walking down a textured room while its focal length holds {zoom[0]:.0f} px, ramps to {zoom[1]:.0f} px, holds, "
             f"and ramps back to {zoom[2]:.0f} px. Every run maps SIMPLE_PINHOLE cameras (the renderer has no lens distortion). "
             "Focal error: |f / f_true - 1| per registered frame; trajectory error: RMS of the camera centres after the best "
             "similarity onto the truth, as % of the true path length. All runs in one process, one after the other, on a machine "
             "shared with other work (wall times are upper bounds).", "",
             *HEADER, *rows, "", *notes, "", "![focal length against frame](zoom_video_focal.png)", "",
             f"## A fixed-focal video ({n_frames // 2} frames of the same walk at {fixed[0]:.0f} px)", "",
             HEADER[0] + " cameras |", HEADER[1] + "---|", *fixed_rows, "", *fixed_notes, ""]
    if pending:
        lines += ["Not run (the script was stopped before them): " + "; ".join(pending) + ".", ""]
    DOC.write_text("\n".join(lines) + "\n")


def fixed_only(video: Path, cameras, n_frames: int, size, started_at: str, keep: Path | None) -> None:
    """Only the fixed-focal video's two runs, written to docs/zoom_video_fixed.md (for a session
    whose time the whole script does not fit)."""
    rows, statement = [], ""
    with tempfile.TemporaryDirectory(prefix="bench-zoom-fixed-") as tmp:
        work = keep or Path(tmp)
        for camera in ("zoom", "single"):
            res, s, dt = run_threeview(video, work / f"threeview_fixed_{camera}", cameras, camera)
            rows.append(row(f"threeview sfm --camera {camera}", n_frames, s, dt) + f" {res.model.num_cameras() if res.model is not None else 0} |")
            if camera == "zoom":
                statement = f"- --camera zoom: {res.report['zoom']['statement']}; mapped as {res.report['zoom']['mapped_as']}."
    fixed = scaled(FIXED, size)
    lines = [f"# A fixed-focal video in `threeview sfm --camera zoom`", "",
             f"Written by `bench/bench_sfm_zoom_video.py --fixed-only` on {datetime.date.today().isoformat()}, run at commit "
             f"{started_at}, {machine()}.", "",
             f"The walk of [zoom_video.md](zoom_video.md) at a fixed {fixed[0]:.0f} px: {n_frames} frames of {size[0]} x {size[1]}, "
             "SIMPLE_PINHOLE cameras.", "", HEADER[0] + " cameras |", HEADER[1] + "---|", *rows, "", statement, ""]
    DOC.with_name("zoom_video_fixed.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def scaled(focal, size) -> tuple[float, ...]:
    """``focal`` (pixels for 800 px wide frames) for frames ``size`` wide: the same fields of view."""
    return tuple(f * size[0] / 800 for f in focal)


def main():
    args = sys.argv[1:]
    n_frames = int(args[args.index("--frames") + 1]) if "--frames" in args else 320
    size = tuple(int(v) for v in args[args.index("--size") + 1].split("x")) if "--size" in args else SIZE
    keep = Path(args[args.index("--keep") + 1]) if "--keep" in args else None
    zoom_video_path, zoom_cams = cached_video("zoom", n_frames, scaled(ZOOM, size), size)
    fixed_video_path, fixed_cams = cached_video("fixed", n_frames // 2, scaled(FIXED, size), size)
    if "--render-only" in args:
        return
    started_at = commit()
    if "--fixed-only" in args:
        return fixed_only(fixed_video_path, fixed_cams, n_frames // 2, size, started_at, keep)
    runs = ["threeview sfm --camera zoom", "pycolmap, one camera per frame, true intrinsics held", "pycolmap, one camera (free)",
            "pycolmap, one camera per frame (free)", "fixed-focal: threeview sfm --camera zoom", "fixed-focal: threeview sfm --camera single"]
    rows, notes, fixed_rows, fixed_notes = [], [], [], []

    def done(run: str) -> None:
        runs.remove(run)
        write_doc(n_frames, size, started_at, rows, notes, fixed_rows, fixed_notes, runs)
        print(f"{run}: done", flush=True)

    with tempfile.TemporaryDirectory(prefix="bench-zoom-video-") as tmp:
        work = keep or Path(tmp)
        res, s, dt = run_threeview(zoom_video_path, work / "threeview_zoom", zoom_cams, "zoom")
        zoom = res.report["zoom"]
        rows.append(row("threeview sfm --camera zoom", n_frames, s, dt))
        determined = [e["frame"] for e in zoom["frames"] if e["determined"]]
        det_err = [s["errors"][f] for f in determined if f in s.get("errors", {})]
        last = n_frames - 1
        notes += [f"- threeview: {zoom['statement']}; mapped as {zoom['mapped_as']}.",
                  "- Its zoom segments: " + ("; ".join(f"{g['direction']} from frame {g['first_frame']} to {g['last_frame']}, "
                                                       f"{g['focal_from']:.0f} -> {g['focal_to']:.0f} px" for g in zoom["segments"])
                                             or "none") + f" (the truth: in over frames {round(0.125 * last)}-{round(0.375 * last)}, "
                  f"out over {round(0.625 * last)}-{round(0.825 * last)}).",
                  f"- Frames whose focal length the fit determines (its standard deviation <= 1 %): {len(determined)} of "
                  f"{len(zoom['frames'])}; their focal error median {100 * np.median(det_err) if det_err else float('nan'):.2f} %, "
                  f"largest {100 * max(det_err) if det_err else float('nan'):.2f} %. The others borrow the fit's value; every "
                  "frame's focal length is held by the mapper.",
                  f"- {len(res.names)} keyframes; threeview's stages (s): " + ", ".join(f"{k} {v:.0f}" for k, v in res.stage_seconds.items())
                  + "."]
        shutil.copy(work / "threeview_zoom" / "focal_zoom.png", DOC.with_name("zoom_video_focal.png"))
        done("threeview sfm --camera zoom")
        frames_dir = work / "frames"
        extract_frames(zoom_video_path, frames_dir)
        for mode, label in (("true", "pycolmap, one camera per frame, true intrinsics held"), ("single", "pycolmap, one camera (free)"),
                            ("per-frame", "pycolmap, one camera per frame (free)")):
            s, dt = run_pycolmap(frames_dir, work / f"pycolmap_{mode}", zoom_cams, mode)
            rows.append(row(label, n_frames, s, dt))
            done(label)
        for camera in ("zoom", "single"):
            res, s, dt = run_threeview(fixed_video_path, work / f"threeview_fixed_{camera}", fixed_cams, camera)
            fixed_rows.append(row(f"threeview sfm --camera {camera}", n_frames // 2, s, dt) +
                              f" {res.model.num_cameras() if res.model is not None else 0} |")
            if camera == "zoom":
                fixed_notes.append(f"- --camera zoom: {res.report['zoom']['statement']}; mapped as {res.report['zoom']['mapped_as']}.")
            done(f"fixed-focal: threeview sfm --camera {camera}")
    print(DOC.read_text())


if __name__ == "__main__":
    main()
