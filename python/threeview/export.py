"""Writing reconstructions: COLMAP models (binary and text, written by pycolmap), coloured PLY
point clouds and JSON. Every file and folder is written under a temporary name and renamed
into place, so an interrupted run never leaves an output that looks complete; the folder
primitives (``staging_folder``, ``move_into_place``, ``write_folder``) are those under every
output folder (``outputs.OutputFolder``, ``batch``'s job folders). Also the one
place that converts between threeview's pixels and COLMAP's."""

from __future__ import annotations

import errno
import json
import os
import shutil
import tempfile
import uuid
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import InvalidInputError

#: COLMAP puts the centre of the top-left pixel at (0.5, 0.5), threeview (OpenCV) at (0, 0):
#: added to principal points and keypoints on the way into COLMAP, removed on the way out.
COLMAP_PIXEL_OFFSET = 0.5
#: threeview pixel -> COLMAP pixel, as a homography.
_TO_COLMAP = np.array([[1.0, 0.0, COLMAP_PIXEL_OFFSET], [0.0, 1.0, COLMAP_PIXEL_OFFSET], [0.0, 0.0, 1.0]])


@contextmanager
def pycolmap_log_level(minimum: int):
    """pycolmap's (glog's) messages below ``minimum`` (1: warnings, 2: errors) silenced for the
    block, the caller's level restored after it."""
    import pycolmap

    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = max(level, minimum)
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = level


def sift_uint8(descriptors: np.ndarray) -> np.ndarray:
    """OpenCV SIFT descriptors (float, 0-255 scale) as COLMAP stores them."""
    return np.clip(np.round(descriptors), 0, 255).astype(np.uint8)


def to_colmap_pixels(points) -> np.ndarray:
    """Pixel coordinates (keypoints (N, 2) or a principal point (2,)) in COLMAP's convention."""
    return np.asarray(points, np.float64) + COLMAP_PIXEL_OFFSET


def from_colmap_pixels(points) -> np.ndarray:
    return np.asarray(points, np.float64) - COLMAP_PIXEL_OFFSET


def fundamental_to_colmap(F: np.ndarray) -> np.ndarray:
    """F of threeview pixels (x_j^T F x_i = 0) -> the same F of COLMAP pixels."""
    Ti = np.linalg.inv(_TO_COLMAP)
    return Ti.T @ np.asarray(F, np.float64) @ Ti


def _partial(path: Path) -> Path:
    return path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.partial")


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = _partial(path)
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def staging_prefix(target: Path) -> str:
    """The name start of ``target``'s staging folders (``.NAME.threeview-``): with the suffix
    ``.partial`` or ``.old`` and mkdtemp's 8 random characters, what a killed run leaves."""
    return f".{Path(target).name}.threeview-"


def staging_folder(target: Path) -> Path:
    """A new empty folder beside ``target`` (the same file system, so one rename moves it into
    place), with the permissions of a folder made by ``mkdir``."""
    target = Path(target)
    path = Path(tempfile.mkdtemp(prefix=staging_prefix(target), suffix=".partial", dir=target.parent))
    path.chmod(0o777 & ~_umask())  # mkdtemp's 0700 would make the result private
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def move_into_place(staging: Path, target: Path, *, replace: bool) -> bool:
    """Rename the folder ``staging`` to ``target`` in one step: an empty ``target`` is taken, a
    non-empty one is replaced whole with ``replace`` (moved aside first, removed after), else
    kept: False, and ``staging`` stays where it is for its caller to remove."""
    staging, target = Path(staging), Path(target)
    old = None
    if target.exists():
        if any(target.iterdir()):
            if not replace:
                return False
            old = Path(tempfile.mkdtemp(prefix=staging_prefix(target), suffix=".old", dir=target.parent))
            os.replace(target, old / "replaced")
        else:
            target.rmdir()
    try:
        os.rename(staging, target)
    except OSError as exc:
        if exc.errno in (errno.EEXIST, errno.ENOTEMPTY):  # filled since the check, by another writer
            return False
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return True


def write_folder(target: Path, fill, *, replace: bool = True) -> bool:
    """Create the folder ``target`` by calling ``fill(staging)`` on a staging folder beside it and
    moving that into place (:func:`move_into_place`), its parents made as needed; nothing is left
    of a failed ``fill``. False when ``target`` was kept (not empty and not ``replace``): nothing
    was written."""
    Path(target).parent.mkdir(parents=True, exist_ok=True)
    staging = staging_folder(target)
    try:
        fill(staging)
        return move_into_place(staging, target, replace=replace)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def write_colmap(reconstruction, folder: Path, *, text: bool = False) -> Path:
    """A pycolmap.Reconstruction as a COLMAP model folder (``*.bin``, or ``*.txt`` with
    ``text``), readable by ``pycolmap.Reconstruction(folder)`` and the COLMAP GUI."""
    folder = Path(folder)
    write_folder(folder, lambda tmp: reconstruction.write_text(str(tmp)) if text else reconstruction.write_binary(str(tmp)))
    return folder


def write_ply(path: Path, xyz: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Binary little-endian PLY of the finite points (x, y, z float32, red, green, blue uint8),
    which Open3D, MeshLab and CloudCompare read."""
    xyz = np.asarray(xyz, np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InvalidInputError(f"invalid xyz: must have shape (N, 3), got {xyz.shape}", "xyz")
    ok = np.isfinite(xyz).all(axis=1)
    rgb = np.full((len(xyz), 3), 200, np.uint8) if colors is None else np.asarray(colors, np.uint8)
    rows = np.empty(int(ok.sum()), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    for k, name in enumerate(("x", "y", "z")):
        rows[name] = xyz[ok, k]
    for k, name in enumerate(("red", "green", "blue")):
        rows[name] = rgb[ok, k]
    header = "\n".join([
        "ply", "format binary_little_endian 1.0", f"element vertex {len(rows)}",
        "property float x", "property float y", "property float z",
        "property uchar red", "property uchar green", "property uchar blue", "end_header",
    ]) + "\n"
    path = Path(path)
    tmp = _partial(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(header.encode("ascii"))
            fh.write(rows.tobytes())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read back a PLY written by :func:`write_ply`: (xyz float64, rgb uint8)."""
    return parse_ply(Path(path).read_bytes())


def parse_ply(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """The contents of a PLY file written by :func:`write_ply`: (xyz float64, rgb uint8)."""
    end = data.index(b"end_header\n") + len(b"end_header\n")
    n = next(int(line.split()[-1]) for line in data[:end].decode("ascii").splitlines() if line.startswith("element vertex"))
    rows = np.frombuffer(data[end:], dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")], count=n)
    return np.c_[rows["x"], rows["y"], rows["z"]].astype(np.float64), np.c_[rows["red"], rows["green"], rows["blue"]]


def write_json(path: Path, payload: dict) -> Path:
    atomic_write_text(Path(path), json.dumps(payload, indent=2, allow_nan=False))
    return Path(path)
