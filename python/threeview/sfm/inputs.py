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
#: A frame becomes a keyframe when the median displacement of its tracked corners since the
#: last keyframe exceeds this fraction of the image diagonal (a few pixels of parallax are
#: not enough for three-view geometry; a static camera never reaches it).
KEYFRAME_PARALLAX = 0.01
#: Below this median displacement (fraction of the diagonal) between first and last frame and
#: between any keyframes, a video counts as static.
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


def read_image(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InvalidInputError(f"invalid image {path}: not an image file OpenCV can read", str(path))
    if min(img.shape[:2]) < 32:
        raise InvalidInputError(f"invalid image {path}: {img.shape[1]}x{img.shape[0]} pixels is too small", str(path))
    return img


def _median_flow(a: np.ndarray, b: np.ndarray, mask=None) -> float:
    """Median displacement (pixels) of Shi-Tomasi corners of grey image ``a`` tracked into
    ``b`` by pyramidal Lucas-Kanade; inf when nothing can be tracked."""
    import cv2

    pts = cv2.goodFeaturesToTrack(a, 400, 0.01, 8, mask=mask)
    if pts is None or len(pts) < 10:
        return float("inf")
    moved, status, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None)
    ok = status.ravel() == 1
    if ok.sum() < 10:
        return float("inf")
    return float(np.median(np.linalg.norm((moved - pts).reshape(-1, 2)[ok], axis=1)))


def read_video(path: Path, *, step: int = 1, keyframes: bool = True, mask=None) -> ImageSet:
    """Every ``step``-th frame of the video; with ``keyframes``, only those whose median corner
    flow since the previous keyframe exceeds ``KEYFRAME_PARALLAX`` of the diagonal. Raises
    ``InvalidInputError`` for an unreadable video and for a static one (no motion)."""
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
    keep = [0]
    if keyframes:
        for n in range(1, len(grey)):
            if _median_flow(grey[keep[-1]], grey[n], small_mask) > KEYFRAME_PARALLAX * diagonal:
                keep.append(n)
    else:
        keep = list(range(len(grey)))
    largest = max(_median_flow(grey[0], grey[n], small_mask) for n in (len(grey) // 2, len(grey) - 1))
    if len(keep) < 3 or (np.isfinite(largest) and largest < STATIC_PARALLAX * diagonal):
        raise InvalidInputError(
            f"invalid video {path}: no motion (median image motion {largest:.1f} px over {len(frames)} frames; "
            f"{len(keep)} keyframes with {100 * KEYFRAME_PARALLAX:g} % parallax): a static camera does not determine a reconstruction",
            str(path))
    return ImageSet([frames[n] for n in keep], [f"frame{indices[n]:06d}.png" for n in keep], None, True, [indices[n] for n in keep], fps)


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
