"""From three images to a three-view initialisation: SIFT features (OpenCV), mutual ratio-test
matching with keypoint indices kept, robust optimal F per pair, the three-view decomposition,
and the points of all three pairs in one frame.

First version of the image pipeline (issue 6): no bundle adjustment, no plots yet.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cameras import ThreeViewResult, decompose, two_view
from .errors import InvalidInputError, ThreeViewError, TooFewMatchesError
from .fundamental import find_fundamental
from .points import SOURCE_NAMES, PointCloud, reconstruct_points

PAIRS = ((0, 1), (0, 2), (1, 2))


@dataclass
class Features:
    keypoints: np.ndarray  # (N, 2) pixels of the full-resolution image
    descriptors: np.ndarray


@dataclass
class PairReport:
    pair: tuple[int, int]
    matches: int
    inliers: int
    mean_sampson_px: float
    F: np.ndarray
    inlier_matches: np.ndarray  # (K, 2) keypoint indices
    two_view: str  # "f_i=..., f_j=..." or the reason two-view self-calibration fails


@dataclass
class Reconstruction:
    image_sizes: list[tuple[int, int]]
    pairs: list[PairReport]
    cameras: ThreeViewResult
    points: PointCloud
    features: list[Features]


def detect(image: np.ndarray, *, n_features: int = 8000, max_size: int | None = 1536, mask=None, clahe: bool = False) -> Features:
    """SIFT on the grey (or CLAHE-enhanced green) image, downscaled so that its larger side is at
    most ``max_size``; keypoints are mapped back to full-resolution pixels."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        img = img[:, :, 1] if clahe else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if clahe:
        img = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(img)
    scale = 1.0
    if max_size and max(img.shape) > max_size:
        scale = max_size / max(img.shape)
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        if mask is not None:
            mask = cv2.resize(np.asarray(mask, np.uint8), (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST)
    sift = cv2.SIFT_create(nfeatures=n_features, contrastThreshold=0.02 if clahe else 0.04)
    kps, desc = sift.detectAndCompute(img, None if mask is None else (np.asarray(mask) > 0).astype(np.uint8))
    pts = np.array([k.pt for k in kps], dtype=np.float64).reshape(-1, 2)
    # Pixel centres at integers: x_full = (x_small + 0.5) / scale - 0.5.
    pts = (pts + 0.5) / scale - 0.5
    return Features(pts, desc if desc is not None else np.zeros((0, 128), np.float32))


def match(a: Features, b: Features, ratio: float = 0.8) -> np.ndarray:
    """Mutual nearest neighbours passing Lowe's ratio test: (K, 2) index pairs."""
    import cv2

    if len(a.descriptors) < 2 or len(b.descriptors) < 2:
        return np.zeros((0, 2), np.int64)
    bf = cv2.BFMatcher(cv2.NORM_L2)
    fwd = bf.knnMatch(a.descriptors, b.descriptors, k=2)
    back = {m.queryIdx: m.trainIdx for m in bf.match(b.descriptors, a.descriptors)}
    out = [(m.queryIdx, m.trainIdx) for p in fwd if len(p) == 2 for m, n in [p]
           if m.distance < ratio * n.distance and back.get(m.trainIdx) == m.queryIdx]
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def reconstruct(
    images,
    *,
    principal_point=None,
    same_camera: bool = False,
    threshold: float = 1.0,
    n_features: int = 8000,
    max_size: int | None = 1536,
    masks=None,
    clahe: bool = False,
    seed: int = 0,
) -> Reconstruction:
    """Three images (numpy arrays, BGR or grey) -> cameras and points (no bundle adjustment).

    Raises ``TooFewMatchesError`` naming the pair when a pair has fewer than 8 inliers, and the
    core's typed errors when the cameras cannot be determined."""
    if len(images) != 3:
        raise InvalidInputError(f"invalid images: need three, got {len(images)}", "images")
    sizes = [(int(np.asarray(im).shape[1]), int(np.asarray(im).shape[0])) for im in images]
    feats = [detect(im, n_features=n_features, max_size=max_size, mask=None if masks is None else masks[k], clahe=clahe)
             for k, im in enumerate(images)]
    pp = np.array([[(w - 1) / 2.0, (h - 1) / 2.0] for w, h in sizes]) if principal_point is None else np.tile(np.asarray(principal_point, float), (3, 1))
    reports = []
    for i, j in PAIRS:
        m = match(feats[i], feats[j])
        if len(m) < 8:
            raise TooFewMatchesError(f"pair ({i}, {j}) has {len(m)} matches, at least 8 are needed", pair=(i, j), got=len(m), needed=8)
        a, b = feats[i].keypoints[m[:, 0]], feats[j].keypoints[m[:, 1]]
        F, mask, info = find_fundamental(a, b, threshold, 0.999, 10_000, seed=seed)
        try:
            tv = two_view(F, a[mask], b[mask], principal_points=pp[[i, j]], f0=float(np.mean([max(s) for s in sizes])), cameras=(i, j))
            tv_text = f"f{i}={tv.focal_lengths[0]:.1f}, f{j}={tv.focal_lengths[1]:.1f}"
        except ThreeViewError as exc:
            tv_text = f"fails: {exc}"
        reports.append(PairReport((i, j), len(m), int(info.num_inliers), info.mean_sampson_px, F, m[mask], tv_text))
    kp = [f.keypoints for f in feats]
    pairs_pts = [(kp[i][r.inlier_matches[:, 0]], kp[j][r.inlier_matches[:, 1]]) for r, (i, j) in zip(reports, PAIRS)]
    cams = decompose(*[r.F for r in reports], *pairs_pts, image_size=sizes, principal_points=pp,
                     focal_mode="equal-project" if same_camera else "free")
    colour_images = [np.asarray(im)[:, :, ::-1] if np.asarray(im).ndim == 3 else np.asarray(im) for im in images]
    cloud = reconstruct_points(cams, kp, [r.inlier_matches for r in reports], images=colour_images)
    return Reconstruction(sizes, reports, cams, cloud, feats)


def write_ply(path: Path, cloud: PointCloud) -> None:
    """Coloured ASCII PLY of the converged points, written atomically."""
    ok = cloud.converged
    xyz = cloud.xyz[ok]
    rgb = cloud.colors[ok] if cloud.colors is not None else np.full((len(xyz), 3), 200, np.uint8)
    lines = ["ply", "format ascii 1.0", f"element vertex {len(xyz)}", "property float x", "property float y", "property float z",
             "property uchar red", "property uchar green", "property uchar blue", "end_header"]
    lines += [f"{p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {c[0]} {c[1]} {c[2]}" for p, c in zip(xyz, rgb)]
    _atomic_write(path, "\n".join(lines) + "\n")


def to_json(rec: Reconstruction) -> dict:
    cams = rec.cameras
    return {
        "cameras": [{"focal_length": c.focal_length, "principal_point": list(map(float, c.principal_point)),
                     "cam_from_world_R": c.R.tolist(), "cam_from_world_t": c.t.tolist(), "image_size": list(rec.image_sizes[k])}
                    for k, c in enumerate(cams.cameras)],
        "pairs": [{"pair": list(r.pair), "matches": r.matches, "inliers": r.inliers, "mean_sampson_px": r.mean_sampson_px,
                   "F": r.F.tolist(), "two_view": r.two_view} for r in rec.pairs],
        "diagnostics": {"focal_condition": cams.focal.condition, "hessian_eigenvalues": list(cams.focal.hessian_eigenvalues),
                        "min_centre_angle_deg": cams.min_centre_angle_deg, "motion_sweeps": cams.motion.iterations,
                        "warnings": list(cams.warnings)},
        "points": {SOURCE_NAMES[k]: int(np.sum(rec.points.source == k)) for k in SOURCE_NAMES}
        | {"median_error_px": float(np.median(rec.points.error_px[rec.points.converged])) if rec.points.converged.any() else None},
    }


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text)
    tmp.replace(path)


def write_outputs(rec: Reconstruction, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    js = out / "reconstruction.json"
    _atomic_write(js, json.dumps(to_json(rec), indent=2))
    ply = out / "points.ply"
    write_ply(ply, rec.points)
    return [js, ply]
