"""threeview sfm on the sinus endoscopy frames (/work/shared/data/endoscopy-sinus) as a
sequence (the folder of frames in order, and a video file made from them), mask (eroded by
5 px) and CLAHE, one camera:

  known intrinsics   --known-focal 677.171 --principal-point 872.127 471.918 (held by the mapper)
  unknown            no prior, principal point at the image centre: the report must say whether
                     the focal length is determined, with its uncertainty
  video              the frames written into an MJPG video, keyframes by parallax or lost
                     overlap (the triplets), every frame mapped; with the known intrinsics and
                     without them; the same video with every frame a keyframe (--all-frames:
                     the folder run's pairs on the decoded frames), and a lossless (FFV1) video
                     with keyframes: what the MJPG encoding costs, apart from the keyframes
  pycolmap           extract_features (the same CLAHE'd green-channel images, the same mask,
                     SIMPLE_PINHOLE with the known intrinsics, one camera), match_sequential
                     (overlap 8), incremental_mapping with the intrinsics held

Against reference_poses.txt (an earlier SfM run, not ground truth): registered frames (of the
17; for the video, keyframes or not), median
rotation error of consecutive pairs (R_j R_i^T), and the trajectory error: the camera centres
aligned to the reference by a similarity (Umeyama), RMS residual as % of the reference path length.
Writes its table into docs/sfm.md (date, commit).

Run: nice -n 10 .venv/bin/python bench/eval_sfm_endoscopy.py [DATA_DIR]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sfm_strecha import ROOT, commit, replace_doc_block  # noqa: E402
from eval_endoscopy import quat_to_R  # noqa: E402

from threeview.export import to_colmap_pixels  # noqa: E402
from threeview.sfm import SfmOptions, sfm  # noqa: E402
from threeview.synthetic import rotation_angle_deg  # noqa: E402

F_TRUE, PP_TRUE = 677.171, (872.127, 471.918)


def reference(path: Path):
    out = {}
    for line in path.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        name, *v = line.split()
        R_wc = quat_to_R(*map(float, v[:4]))
        out[name] = (R_wc.T, np.array(list(map(float, v[4:7]))))  # cam_from_world R, centre
    return out


def umeyama_rms(src: np.ndarray, dst: np.ndarray) -> float:
    """RMS residual of the best similarity mapping src onto dst."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / (a**2).sum(1).mean()
    return float(np.sqrt(np.mean(np.sum((s * a @ R.T - b) ** 2, axis=1))))


def score(model, ref, stem_of):
    """(registered, median consecutive rotation error deg, trajectory RMS % of path length)."""
    poses = {}
    for im in model.images.values() if model is not None else []:
        if im.has_pose:
            p = im.cam_from_world()
            R = p.rotation.matrix()
            poses[stem_of(im.name)] = (R, -R.T @ np.asarray(p.translation))
    names = sorted(n for n in poses if n in ref)
    if len(names) < 3:
        return len(poses), float("nan"), float("nan")
    rerr = [rotation_angle_deg(poses[b][0] @ poses[a][0].T, ref[b][0] @ ref[a][0].T) for a, b in zip(names, names[1:])]
    est = np.array([poses[n][1] for n in names])
    dst = np.array([ref[n][1] for n in names])
    path = float(np.sum(np.linalg.norm(np.diff(dst, axis=0), axis=1)))
    return len(poses), float(np.median(rerr)), 100 * umeyama_rms(est, dst) / path


def prepared(root: Path):
    import cv2

    mask = cv2.imread(str(root / "mask.bmp"), cv2.IMREAD_GRAYSCALE)
    mask = cv2.erode((mask > 0).astype(np.uint8) * 255, np.ones((11, 11), np.uint8))
    return sorted((root / "images").glob("*.jpg")), mask


def write_video(frames, path: Path, codec: str) -> Path:
    """The frames (image files, in order) as a 10 fps video of OpenCV's ``codec`` at ``path``."""
    import cv2

    first = cv2.imread(str(frames[0]))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), 10, (first.shape[1], first.shape[0]))
    for p in frames:
        writer.write(cv2.imread(str(p)))
    writer.release()
    return path


def run_pycolmap(frames, mask, ref, work: Path):
    import cv2
    import pycolmap

    img_dir = work / "clahe"
    img_dir.mkdir()
    clahe = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8))
    for p in frames:
        cv2.imwrite(str(img_dir / (p.stem + ".png")), clahe.apply(cv2.imread(str(p))[:, :, 1]))
    cv2.imwrite(str(work / "mask.png"), mask)
    db = work / "colmap.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_PINHOLE"
    reader.camera_params = ",".join(map(str, [F_TRUE, *to_colmap_pixels(PP_TRUE)]))
    reader.camera_mask_path = str(work / "mask.png")
    t0 = time.perf_counter()
    pycolmap.extract_features(db, img_dir, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader, device=pycolmap.Device.cpu)
    pairing = pycolmap.SequentialPairingOptions()
    pairing.overlap = 8
    pycolmap.match_sequential(db, pairing_options=pairing, device=pycolmap.Device.cpu)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.multiple_models = False
    opts.random_seed = 0
    opts.ba_refine_focal_length = False
    opts.ba_refine_principal_point = False
    (work / "sparse").mkdir()
    recs = pycolmap.incremental_mapping(db, img_dir, work / "sparse", opts)
    dt = time.perf_counter() - t0
    model = max(recs.values(), key=lambda r: r.num_reg_images()) if recs else None
    return score(model, ref, lambda n: Path(n).stem), dt


def main():
    started_at = commit()
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT.parent / "shared" / "data"
    root = root / "endoscopy-sinus"
    ref = reference(root / "reference_poses.txt")
    frames, mask = prepared(root)
    common = dict(clahe=True, mask=mask, sequence=True, camera="single", verbose=False)
    rows, statements = [], []
    with tempfile.TemporaryDirectory(prefix="bench-endo-") as tmp:
        work = Path(tmp)
        for label, extra in (("threeview sfm, known intrinsics", dict(known_focal=F_TRUE, principal_point=PP_TRUE)),
                             ("threeview sfm, unknown intrinsics", {})):
            t0 = time.perf_counter()
            res = sfm(root / "images", work / label.replace(" ", "_").replace(",", ""), SfmOptions(**common, **extra))
            dt = time.perf_counter() - t0
            reg, rot, traj = score(res.model, ref, lambda n: Path(n).stem)
            cam = res.calibrations[0]
            mapped = [f for f in res.mapped_focal_lengths() if f is not None]
            rows.append(f"| {label} | {reg}/{len(frames)} | {rot:.3f} deg | {traj:.2f} % | "
                        f"{np.median(mapped) if mapped else float('nan'):.0f} px | {dt:.0f} s |")
            statements.append(f"- {label}: {cam.statement}")
        videos = {codec: write_video(frames, work / f"frames_{codec}.avi", codec) for codec in ("MJPG", "FFV1")}
        # Frame k of the video is the k-th of the sorted frames.
        stem_of = lambda n: frames[int(n[5:11])].stem  # noqa: E731
        known = dict(known_focal=F_TRUE, principal_point=PP_TRUE)
        for label, codec, extra in (("known intrinsics", "MJPG", known), ("unknown intrinsics", "MJPG", {}),
                                    ("every frame a keyframe, known intrinsics", "MJPG", {**known, "keyframes": False}),
                                    ("lossless (FFV1), known intrinsics", "FFV1", known),
                                    ("lossless (FFV1), unknown intrinsics", "FFV1", {})):
            out = work / ("video_" + label.replace(" ", "_").replace(",", "").replace("(", "").replace(")", ""))
            t0 = time.perf_counter()
            res = sfm(videos[codec], out, SfmOptions(**{**common, "sequence": False}, **extra))
            dt = time.perf_counter() - t0
            reg, rot, traj = score(res.model, ref, stem_of)
            per_frame = res.report["frames"]
            keyframes = [e for e in per_frame if e["keyframe"]]
            mapped = [f for f in res.mapped_focal_lengths() if f is not None]
            rows.append(f"| threeview sfm, video, {label} | {reg}/{len(frames)} frames ({sum(e['registered'] for e in keyframes)}/"
                        f"{len(keyframes)} keyframes, {sum(e['registered'] and not e['keyframe'] for e in per_frame)}/"
                        f"{len(per_frame) - len(keyframes)} frames between them) | {rot:.3f} deg | {traj:.2f} % | "
                        f"{np.median(mapped) if mapped else float('nan'):.0f} px{' (held)' if 'known_focal' in extra else ''} | {dt:.0f} s |")
            tum = out / "trajectory_tum.txt"
            poses = sum(1 for line in tum.read_text().splitlines() if not line.startswith("#")) if tum.exists() else 0
            statements.append(f"- video, {label}: {res.calibrations[0].statement}; TUM trajectory of {poses} frames; keyframes: "
                              f"{', '.join(str(e['frame']) for e in keyframes)}")
        (reg, rot, traj), dt = run_pycolmap(frames, mask, ref, work)
        rows.append(f"| pycolmap incremental, known intrinsics | {reg}/{len(frames)} | {rot:.3f} deg | {traj:.2f} % | {F_TRUE:.0f} px (held) | {dt:.0f} s |")
    table = ["| run | registered | median rotation error (consecutive) | trajectory error (% of path) | focal length | wall time |",
             "|---|---|---|---|---|---|", *rows, "", "What the reports say about the focal length:", "", *statements]
    print("\n".join(table))
    replace_doc_block("eval_sfm_endoscopy", table, f"run at commit {started_at}")


if __name__ == "__main__":
    main()
