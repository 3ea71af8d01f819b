"""The images of a run: a folder, a glob or a list of image files, or a video file (OpenCV reads
it) thinned by a frame step and, by default, to keyframes with enough parallax."""

from __future__ import annotations

import glob as globmod
import os
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError
from ..features import usable_cores
from ..images import as_image, pixel_digest, read_image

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
    #: BGR uint8 images given in memory (``sfm`` writes them to ``OUT/images/``); empty when the
    #: images are the files ``names`` in ``folder``, as a folder, a glob and a video's frames are.
    images: list[np.ndarray]
    names: list[str]  # relative to ``folder``
    #: Where the named image files are (None: ``images`` in memory, not on disk).
    folder: Path | None = None
    is_video: bool = False
    #: Frame index in the video of each image (videos only).
    frame_indices: list[int] = field(default_factory=list)
    fps: float | None = None
    #: The frame indices of the frames (after the frame step) that are not keyframes, the files
    #: ``frame_name(f)`` in ``folder``: mapped with the keyframes but left out of the triplets.
    between: list[int] = field(default_factory=list)
    #: (width, height) of each image (default: those of ``images``).
    sizes: list[tuple[int, int]] = field(default_factory=list)
    #: The temporary folder holding a video's frames when the caller gave none: removed with the set.
    scratch: tempfile.TemporaryDirectory | None = field(default=None, repr=False, compare=False)
    #: Each image's focal length (pixels) from its EXIF tags, None where it has none (videos and
    #: images in memory have none): the prior where the images do not determine it.
    exif_focal: list[float | None] = field(default_factory=list)

    def __post_init__(self):
        if not self.sizes:
            self.sizes = [(im.shape[1], im.shape[0]) for im in self.images]
        if len(self.sizes) != len(self.names):
            raise InvalidInputError(f"invalid image set: {len(self.names)} names for {len(self.sizes)} images", "images")
        if not self.exif_focal:
            self.exif_focal = [None] * len(self.names)
        if len(self.exif_focal) != len(self.names):
            raise InvalidInputError(f"invalid image set: {len(self.exif_focal)} EXIF focal lengths for {len(self.names)} images", "images")


def frame_name(index: int) -> str:
    return f"frame{index:06d}.png"


#: EXIF tags that give a focal length (Exif IFD): FocalLengthIn35mmFilm and FocalLength (mm).
_EXIF_IFD, _FOCAL_35MM, _FOCAL_MM = 0x8769, 0xA405, 0x920A
#: COLMAP's diagonal of the 36 x 24 mm film, over which it scales a 35 mm-equivalent focal length.
_FILM_DIAGONAL_MM = 43.27


def exif_focal_length(path: Path) -> float | None:
    """The focal length in pixels that COLMAP reads from an image file's EXIF, None when the file
    has no usable tag. As COLMAP (`Bitmap::ExifFocalLength`): the 35 mm-equivalent focal length
    times the image's diagonal over the film's, first; else the focal length in mm over the sensor
    width of COLMAP's camera database. The first needs only the header (Pillow reads just that);
    for the second pycolmap decodes the file (0.1 s for 6 megapixels)."""
    try:
        from PIL import Image

        with Image.open(path) as im:
            tags, (w, h) = im.getexif().get_ifd(_EXIF_IFD), im.size
        f35 = float(tags.get(_FOCAL_35MM) or 0)
        if f35 > 0:
            return f35 * float(np.hypot(w, h)) / _FILM_DIAGONAL_MM
        if not tags.get(_FOCAL_MM):
            return None
        import pycolmap

        bitmap = pycolmap.Bitmap.read(str(path), False)
        f = None if bitmap is None else bitmap.exif_focal_length()
    except (OSError, ValueError, TypeError, SyntaxError):  # no header Pillow can read, or a malformed EXIF block
        return None
    return float(f) if f is not None and np.isfinite(f) and f > 0 else None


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


class KeyframeSelector:
    """The keyframe rule, online: it sees each grey frame once after the first and keeps only
    the last keyframe and its corners."""

    def __init__(self, first: np.ndarray, mask=None):
        self.mask, self.diagonal = mask, float(np.hypot(*first.shape[:2]))
        self.last, self.pts = first, corners(first, mask)
        #: The median motion (pixels) from each keyframe to the next (the static-video test's).
        self.flows: list[float] = []

    def offer(self, grey: np.ndarray) -> bool:
        """Whether ``grey`` is the next keyframe: enough parallax (``KEYFRAME_PARALLAX``) or too
        little overlap (``KEYFRAME_OVERLAP``) since the last one."""
        flow, tracked = track(self.last, grey, self.mask, self.pts)
        if flow > KEYFRAME_PARALLAX * self.diagonal or tracked < KEYFRAME_OVERLAP:
            self.last, self.pts = grey, corners(grey, self.mask)
            self.flows.append(flow)
            return True
        return False


def select_keyframes(grey: list[np.ndarray], mask=None) -> list[int]:
    """Indices of the keyframes of grey frames: the first, then each that ``KeyframeSelector``
    takes."""
    selector = KeyframeSelector(grey[0], mask)
    return [0] + [n for n in range(1, len(grey)) if selector.offer(grey[n])]


def read_video(path: Path, *, step: int = 1, keyframes: bool = True, mask=None, folder: Path | None = None) -> ImageSet:
    """Every ``step``-th frame of the video; with ``keyframes``, those chosen by
    ``KeyframeSelector`` are the images of the view graph and the others are kept in
    ``between``. Each frame is written to ``folder`` (default: a temporary folder the set
    owns) as the lossless PNG ``frame_name(index)`` as it is read, then dropped: the set holds
    names, and memory does not grow with the video's length. Raises ``InvalidInputError`` for
    an unreadable video and for a static one (no motion)."""
    import cv2

    if step < 1:
        raise InvalidInputError(f"invalid frame step: {step}, expected at least 1", "step")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InvalidInputError(f"invalid video {path}: OpenCV cannot open it", str(path))
    scratch = tempfile.TemporaryDirectory(prefix="threeview-frames-") if folder is None else None
    try:
        return _stream_video(cap, Path(path), step, keyframes, mask, Path(scratch.name if scratch else folder), scratch)
    except BaseException:
        if scratch is not None:
            scratch.cleanup()
        raise
    finally:
        cap.release()


def _stream_video(cap, path: Path, step: int, keyframes: bool, mask, folder: Path, scratch) -> ImageSet:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    fps = cap.get(cv2.CAP_PROP_FPS) or None
    small_mask = None if mask is None else (np.asarray(mask) > 0).astype(np.uint8)
    indices: list[int] = []  # frame index of each frame after the step
    keep: list[int] = []  # positions in ``indices`` of the keyframes
    every_flow: list[float] = []  # without keyframes: the motion between consecutive frames
    first = previous = selector = None
    k = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        if k == 0:  # frames the stages cannot use are refused at the first, not after the video
            as_image(frame, f"video {path}", str(path))
        if k % step == 0:
            name = folder / frame_name(k)
            if not cv2.imwrite(str(name), frame):
                raise OSError(f"cannot write {name}")
            grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            n = len(indices)
            indices.append(k)
            if n == 0:
                first, size = grey, (frame.shape[1], frame.shape[0])
                selector = KeyframeSelector(grey, small_mask) if keyframes else None
                is_keyframe = True
            elif keyframes:
                is_keyframe = selector.offer(grey)
            else:
                every_flow.append(track(previous, grey, small_mask)[0])
                is_keyframe = True
            if is_keyframe:
                keep.append(n)
            previous = grey
        k += 1
    if len(indices) < 3:
        raise InvalidInputError(f"invalid video {path}: {len(indices)} frames at step {step}, at least 3 are needed", str(path))
    # The middle frame is known only at the end: read back from its PNG (lossless, so the grey
    # is the decoded frame's) rather than holding half of the video.
    middle = cv2.cvtColor(read_image(folder / frame_name(indices[len(indices) // 2]), strict=False), cv2.COLOR_BGR2GRAY)
    diagonal = float(np.hypot(*first.shape))
    # Lost tracks are no evidence of motion (a static camera whose view changes loses them
    # too): the largest motion measured from the first frame or between keyframes (the
    # selector measured those when it took each keyframe).
    flows = [track(first, middle, small_mask)[0], track(first, previous, small_mask)[0],
             *(selector.flows if keyframes else every_flow)]
    largest = max((f for f in flows if np.isfinite(f)), default=float("inf"))
    if len(keep) < 3 or largest < STATIC_PARALLAX * diagonal:
        raise InvalidInputError(
            f"invalid video {path}: no motion (median image motion {largest:.1f} px over {len(indices)} frames; "
            f"{len(keep)} keyframes with {100 * KEYFRAME_PARALLAX:g} % parallax or {100 * KEYFRAME_OVERLAP:g} % overlap): "
            "a static camera does not determine a reconstruction",
            str(path))
    kept = set(keep)
    return ImageSet([], [frame_name(indices[n]) for n in keep], folder, True, [indices[n] for n in keep], fps,
                    [indices[n] for n in range(len(indices)) if n not in kept], [size] * len(keep), scratch)


def read_inputs(source, *, step: int = 1, keyframes: bool | None = None, mask=None, frames_dir: Path | None = None,
                exif: bool = True) -> ImageSet:
    """``source``: a folder of images (sorted by name), a glob pattern, a list of image files, or
    one video file. Photo sets keep every image; ``keyframes`` (default: on for videos) selects
    frames by parallax. A video's frames are written to ``frames_dir`` (``read_video``).
    ``exif``: read each image file's EXIF focal length (``exif_focal_length``)."""
    if isinstance(source, (list, tuple)):
        paths = [Path(p) for p in source]
    else:
        src = Path(source)
        if src.is_dir():
            paths = sorted(p for p in src.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        elif src.is_file() and src.suffix.lower() in VIDEO_SUFFIXES:
            return read_video(src, step=step, keyframes=True if keyframes is None else keyframes, mask=mask, folder=frames_dir)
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
    # Absolute, symbolic links kept: a folder of links (to several scenes, or to a dataset
    # elsewhere) names its images by the links' names, as the user sees them.
    paths = [Path(os.path.abspath(p)) for p in paths]
    folder = Path(os.path.commonpath([p.parent for p in paths]))
    # Each image read once to check it, then only its size and its pixels' digest kept: the
    # stages read the files. The decoders release the GIL: one thread per core (the first bad
    # file still raises).
    with ThreadPoolExecutor(usable_cores()) as pool:
        sizes, digests = zip(*pool.map(_size_and_digest, paths))
        exif_focal = list(pool.map(exif_focal_length, paths)) if exif else [None] * len(paths)
    names = [p.relative_to(folder).as_posix() for p in paths]
    _refuse_repeated_images(names, digests)
    return ImageSet([], names, folder, sizes=list(sizes), exif_focal=exif_focal)


def _size_and_digest(path: Path) -> tuple[tuple[int, int], str]:
    img = read_image(path)
    return (img.shape[1], img.shape[0]), pixel_digest(img)


def _refuse_repeated_images(names, digests) -> None:
    """Files that hold the same image (identical pixels) are one view, not several: two views
    with no baseline, which no triplet or model can use (such a set used to end in a report
    and no model)."""
    files: dict[str, list[str]] = {}
    for name, digest in zip(names, digests):
        files.setdefault(digest, []).append(name)
    repeated = [group for group in files.values() if len(group) > 1]
    if repeated:
        raise InvalidInputError("invalid input: " + "; ".join(", ".join(group) for group in repeated)
                                + " hold the same image (identical pixels); give each view once", "input")
