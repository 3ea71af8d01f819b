"""The images of a run: a folder, a glob or a list of image files, or a video file (OpenCV reads
it) thinned by a frame step and, by default, to keyframes with enough parallax."""

from __future__ import annotations

import glob as globmod
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}
VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg"}
#: A frame becomes a keyframe when the median displacement of the last keyframe's corners
#: tracked into it exceeds this fraction of the image diagonal (a few pixels of parallax are
#: not enough for three-view geometry; a static camera never reaches it) ...
KEYFRAME_PARALLAX = 0.01
#: ... or when fewer than this fraction of those corners are still tracked into it (forward-
#: backward consistent): sequential matching and the triplets need what consecutive keyframes
#: share, and a triplet of them shares about the square of this fraction (a quarter). Slow
#: motion that blurs or re-lights the view (an endoscope carries its light) loses the overlap
#: long before it reaches the parallax; without this, keyframes would lose each other.
KEYFRAME_OVERLAP = 0.5
#: Forward-backward error (pixels) below which a Lucas-Kanade track counts as consistent
#: (the test of Kalal, Mikolajczyk and Matas, "Forward-backward error", ICPR 2010).
FB_ERROR_PX = 1.0
#: Corners tracked from a keyframe (Shi-Tomasi; at least this many for a usable measure).
TRACK_CORNERS, MIN_TRACKS = 400, 10
#: Below this median displacement (fraction of the diagonal) from the first frame to the middle
#: and the last one and between consecutive keyframes, a video counts as static.
STATIC_PARALLAX = 0.005


@dataclass
class ImageSet:
    images: list[np.ndarray]  # BGR uint8
    names: list[str]  # relative to ``folder``
    #: Where the named image files are (None: frames of a video, not on disk).
    folder: Path | None = None
    is_video: bool = False
    #: Frame index in the video of each image (videos only).
    frame_indices: list[int] = field(default_factory=list)
    fps: float | None = None
    #: The frames (after the frame step) that are not keyframes: (frame index, BGR image),
    #: mapped with the keyframes but left out of the triplets.
    between: list[tuple[int, np.ndarray]] = field(default_factory=list)


def frame_name(index: int) -> str:
    return f"frame{index:06d}.png"


def read_image(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InvalidInputError(f"invalid image {path}: not an image file OpenCV can read", str(path))
    if min(img.shape[:2]) < 32:
        raise InvalidInputError(f"invalid image {path}: {img.shape[1]}x{img.shape[0]} pixels is too small", str(path))
    return img


def corners(grey: np.ndarray, mask=None):
    """The Shi-Tomasi corners that ``track`` follows, or None when there are too few."""
    import cv2

    pts = cv2.goodFeaturesToTrack(grey, TRACK_CORNERS, 0.01, 8, mask=mask)
    return None if pts is None or len(pts) < MIN_TRACKS else pts


def track(a: np.ndarray, b: np.ndarray, mask=None, pts=None) -> tuple[float, float]:
    """(median displacement in pixels, fraction still tracked) of the corners ``pts`` of grey
    image ``a`` (default: ``corners(a, mask)``) tracked into ``b`` by pyramidal Lucas-Kanade, a
    track kept when tracking it back lands within ``FB_ERROR_PX``; (inf, 0) when nothing can
    be tracked."""
    import cv2

    pts = corners(a, mask) if pts is None else pts
    if pts is None:
        return float("inf"), 0.0
    moved, status, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None)
    back, status_back, _ = cv2.calcOpticalFlowPyrLK(b, a, moved, None)
    ok = (status.ravel() == 1) & (status_back.ravel() == 1) & (np.linalg.norm((back - pts).reshape(-1, 2), axis=1) < FB_ERROR_PX)
    if ok.sum() < MIN_TRACKS:
        return float("inf"), float(ok.mean())
    return float(np.median(np.linalg.norm((moved - pts).reshape(-1, 2)[ok], axis=1))), float(ok.mean())


def select_keyframes(grey: list[np.ndarray], mask=None) -> list[int]:
    """Indices of the keyframes of grey frames: the first, then each frame with enough
    parallax (``KEYFRAME_PARALLAX``) or too little overlap (``KEYFRAME_OVERLAP``) since the
    last keyframe."""
    diagonal = float(np.hypot(*grey[0].shape[:2]))
    keep, pts = [0], corners(grey[0], mask)
    for n in range(1, len(grey)):
        flow, tracked = track(grey[keep[-1]], grey[n], mask, pts)
        if flow > KEYFRAME_PARALLAX * diagonal or tracked < KEYFRAME_OVERLAP:
            keep.append(n)
            pts = corners(grey[n], mask)
    return keep


def read_video(path: Path, *, step: int = 1, keyframes: bool = True, mask=None) -> ImageSet:
    """Every ``step``-th frame of the video; with ``keyframes``, those chosen by
    ``select_keyframes`` are the images of the view graph and the others are kept in
    ``between``. Raises ``InvalidInputError`` for an unreadable video and for a static one
    (no motion)."""
    import cv2

    if step < 1:
        raise InvalidInputError(f"invalid frame step: {step}, expected at least 1", "step")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InvalidInputError(f"invalid video {path}: OpenCV cannot open it", str(path))
    fps = cap.get(cv2.CAP_PROP_FPS) or None
    frames, indices = [], []
    k = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        if k % step == 0:
            frames.append(frame)
            indices.append(k)
        k += 1
    cap.release()
    if len(frames) < 3:
        raise InvalidInputError(f"invalid video {path}: {len(frames)} frames at step {step}, at least 3 are needed", str(path))
    grey = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames]
    small_mask = None if mask is None else (np.asarray(mask) > 0).astype(np.uint8)
    diagonal = float(np.hypot(*grey[0].shape))
    keep = select_keyframes(grey, small_mask) if keyframes else list(range(len(grey)))
    # Lost tracks are no evidence of motion (a static camera whose view changes loses them
    # too): the largest motion measured from the first frame or between keyframes.
    pairs = [(0, len(grey) // 2), (0, len(grey) - 1), *zip(keep, keep[1:])]
    flows = [track(grey[a], grey[b], small_mask)[0] for a, b in pairs]
    largest = max((f for f in flows if np.isfinite(f)), default=float("inf"))
    if len(keep) < 3 or largest < STATIC_PARALLAX * diagonal:
        raise InvalidInputError(
            f"invalid video {path}: no motion (median image motion {largest:.1f} px over {len(frames)} frames; "
            f"{len(keep)} keyframes with {100 * KEYFRAME_PARALLAX:g} % parallax or {100 * KEYFRAME_OVERLAP:g} % overlap): "
            "a static camera does not determine a reconstruction",
            str(path))
    kept = set(keep)
    return ImageSet([frames[n] for n in keep], [frame_name(indices[n]) for n in keep], None, True, [indices[n] for n in keep], fps,
                    [(indices[n], frames[n]) for n in range(len(frames)) if n not in kept])


def read_inputs(source, *, step: int = 1, keyframes: bool | None = None, mask=None) -> ImageSet:
    """``source``: a folder of images (sorted by name), a glob pattern, a list of image files, or
    one video file. Photo sets keep every image; ``keyframes`` (default: on for videos) selects
    frames by parallax."""
    if isinstance(source, (list, tuple)):
        paths = [Path(p) for p in source]
    else:
        src = Path(source)
        if src.is_dir():
            paths = sorted(p for p in src.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        elif src.is_file() and src.suffix.lower() in VIDEO_SUFFIXES:
            return read_video(src, step=step, keyframes=True if keyframes is None else keyframes, mask=mask)
        elif src.is_file():
            paths = [src]
        else:
            paths = sorted(Path(p) for p in globmod.glob(str(source)) if Path(p).suffix.lower() in IMAGE_SUFFIXES)
            if not paths:
                raise InvalidInputError(f"invalid input {source}: no such folder, video or image files", "input")
    if step < 1:
        raise InvalidInputError(f"invalid frame step: {step}, expected at least 1", "step")
    paths = paths[::step]
    if len(paths) < 3:
        raise InvalidInputError(f"invalid input {source}: {len(paths)} images, at least 3 are needed", "input")
    for p in paths:
        if not p.is_file():
            raise InvalidInputError(f"invalid image {p}: no such file", str(p))
    paths = [p.resolve() for p in paths]
    folder = Path(os.path.commonpath([p.parent for p in paths]))
    return ImageSet([read_image(p) for p in paths], [p.relative_to(folder).as_posix() for p in paths], folder)
