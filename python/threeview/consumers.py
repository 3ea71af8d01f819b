"""The outputs the next tools read, from a mapped ``pycolmap.Reconstruction`` (COLMAP's pixels and
camera models): nerfstudio's ``transforms.json``, and COLMAP's dense workspace of undistorted
images with their pinhole model, which COLMAP's MVS, 3D Gaussian Splatting and NeRF trainers
take as they are. A module of its own: ``export.py`` holds the format-neutral writers every
command shares and the one conversion of threeview's pixels, this one the conventions of two
consumers; and it serves any mapped model (``sfm``'s ``colmap/``, ``reconstruct``'s
``colmap/refined``), so it is not under ``sfm/``.

nerfstudio's conventions, as its own converter (``process_data/colmap_utils.colmap_to_json``)
writes them and its reader (``data/dataparsers/nerfstudio_dataparser.py``) reads them:

- ``transform_matrix``: camera-to-world, 4 x 4, camera axes OpenGL's (x right, y up, z back:
  COLMAP's y and z negated), world axes COLMAP's with y and z swapped and the new z negated
  (``applied_transform``, recorded in the file as nerfstudio does, so that its exports map
  back into the COLMAP model's frame). ``sparse_pc.ply``: the model's points in that world
  frame (``ply_file_path``; splatfacto starts from them).
- Pixels: COLMAP's ``cx, cy`` as they are. nerfstudio casts the ray of pixel (row i, column j)
  through (j + 0.5, i + 0.5) (``Cameras.get_image_coords``, ``pixel_offset=0.5``), the centre
  of the first pixel at 0.5 as in COLMAP.
- ``camera_model`` at the top level always: the reader takes it from there only (one camera
  type for all frames; ``colmap_to_json`` leaves it out when the cameras differ, and a fisheye
  set then reads as perspective). The intrinsics too when every frame has the same, else in
  each frame.
- ``file_path``: relative to the folder of ``transforms.json``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InvalidInputError, OutputError
from .export import pycolmap_log_level, write_colmap, write_json, write_ply

TRANSFORMS = "transforms.json"
POINTS = "sparse_pc.ply"  # nerfstudio's name
#: COLMAP's world -> nerfstudio's (``colmap_to_json``'s ``applied_transform``): COLMAP's
#: cameras mostly have y down, nerfstudio's world has z up.
WORLD_TO_NERFSTUDIO = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
#: COLMAP camera model -> (nerfstudio's model, COLMAP's parameters under nerfstudio's names;
#: "f": fl_x = fl_y). Each pair is the same function: OpenCV's radial-tangential or fisheye
#: (equidistant) distortion with the terms COLMAP's model lacks at zero.
NERFSTUDIO_MODELS = {
    "SIMPLE_PINHOLE": ("PINHOLE", ("f", "cx", "cy")),
    "PINHOLE": ("PINHOLE", ("fl_x", "fl_y", "cx", "cy")),
    "SIMPLE_RADIAL": ("OPENCV", ("f", "cx", "cy", "k1")),
    "RADIAL": ("OPENCV", ("f", "cx", "cy", "k1", "k2")),
    "OPENCV": ("OPENCV", ("fl_x", "fl_y", "cx", "cy", "k1", "k2", "p1", "p2")),
    "SIMPLE_FISHEYE": ("OPENCV_FISHEYE", ("f", "cx", "cy")),
    "FISHEYE": ("OPENCV_FISHEYE", ("fl_x", "fl_y", "cx", "cy")),
    "SIMPLE_RADIAL_FISHEYE": ("OPENCV_FISHEYE", ("f", "cx", "cy", "k1")),
    "RADIAL_FISHEYE": ("OPENCV_FISHEYE", ("f", "cx", "cy", "k1", "k2")),
    "OPENCV_FISHEYE": ("OPENCV_FISHEYE", ("fl_x", "fl_y", "cx", "cy", "k1", "k2", "k3", "k4")),
}
#: nerfstudio's distortion terms per model (zero where COLMAP's model has fewer), in the order
#: that decides the file's model when the cameras differ: a pinhole camera among OPENCV ones is
#: an OPENCV camera without distortion.
DISTORTION = {"PINHOLE": (), "OPENCV": ("k1", "k2", "p1", "p2"), "OPENCV_FISHEYE": ("k1", "k2", "k3", "k4")}


def nerfstudio_camera(camera) -> tuple[str, dict]:
    """(nerfstudio's camera model, ``w, h, fl_x, fl_y, cx, cy`` and the distortion terms the
    COLMAP model has) of a ``pycolmap.Camera``; InvalidInputError for a model nerfstudio cannot
    express (FULL_OPENCV's rational terms, FOV, thin prism, division, ...)."""
    name = camera.model.name
    if name not in NERFSTUDIO_MODELS:
        raise InvalidInputError(f"invalid camera_model: nerfstudio's transforms.json cannot express COLMAP's {name} "
                                f"camera (it can: {', '.join(NERFSTUDIO_MODELS)})", "camera_model")
    model, keys = NERFSTUDIO_MODELS[name]
    values = {"w": int(camera.width), "h": int(camera.height)}
    for key, value in zip(keys, camera.params):
        values.update(dict.fromkeys(("fl_x", "fl_y") if key == "f" else (key,), float(value)))
    return model, values


def write_transforms(model, folder: Path, image_dir: Path) -> list[Path]:
    """nerfstudio's ``transforms.json`` and ``sparse_pc.ply`` in ``folder``, of ``model``'s
    registered images (their files ``image_dir / name``). InvalidInputError for a camera that
    nerfstudio cannot express, or fisheye and perspective cameras in one model (one
    ``camera_model`` per file)."""
    folder, image_dir = Path(folder).absolute(), Path(image_dir).absolute()
    images = sorted((im for im in model.images.values() if im.has_pose), key=lambda im: im.name)
    cameras = {cid: nerfstudio_camera(model.cameras[cid]) for cid in sorted({im.camera_id for im in images})}
    kinds = {kind for kind, _ in cameras.values()}
    if "OPENCV_FISHEYE" in kinds and len(kinds) > 1:
        raise InvalidInputError("invalid camera_model: nerfstudio reads one camera model for all frames of a transforms.json, "
                                "and this model has fisheye and perspective cameras", "camera_model")
    kind = max(kinds, key=list(DISTORTION).index, default="PINHOLE")
    intrinsics = {cid: {**values, **{k: values.get(k, 0.0) for k in DISTORTION[kind]}} for cid, (_, values) in cameras.items()}
    shared = len({tuple(intrinsics[im.camera_id].items()) for im in images}) <= 1
    world = np.eye(4)
    world[:3, :3] = WORLD_TO_NERFSTUDIO
    frames = []
    for im in images:
        pose = im.cam_from_world()
        R, t = pose.rotation.matrix(), np.asarray(pose.translation)
        c2w = np.eye(4)
        c2w[:3, :3], c2w[:3, 3] = R.T, -R.T @ t
        c2w = world @ c2w @ np.diag([1.0, -1.0, -1.0, 1.0])  # nerfstudio's world axes; OpenGL's camera axes
        frames.append({"file_path": Path(os.path.relpath(image_dir / im.name, folder)).as_posix(), "transform_matrix": c2w.tolist(),
                       "colmap_im_id": int(im.image_id), **({} if shared else intrinsics[im.camera_id])})
    top = intrinsics[images[0].camera_id] if shared and images else {}
    points = list(model.points3D.values())
    xyz = np.array([p.xyz for p in points]).reshape(-1, 3) @ WORLD_TO_NERFSTUDIO.T
    rgb = np.array([p.color for p in points], np.uint8).reshape(-1, 3)
    ply = write_ply(folder / POINTS, xyz, rgb)
    transforms = write_json(folder / TRANSFORMS, {"camera_model": kind, **top, "frames": frames,
                                                  "applied_transform": world[:3].tolist(), "ply_file_path": POINTS})
    return [transforms, ply]


def write_dense(model_dir: Path, image_dir: Path, folder: Path):
    """COLMAP's dense workspace in ``folder`` (``pycolmap.undistort_images``, COLMAP's
    ``image_undistorter``): the registered images of the model in ``model_dir`` undistorted
    (``images/``, each at its camera's size), their model with PINHOLE cameras, the same poses
    and points (``sparse/``, where COLMAP's MVS reads it, and the same in ``sparse/0/``, where 3D
    Gaussian Splatting's reader looks first), ``stereo/`` and COLMAP's MVS scripts, and its
    ``transforms.json``. A camera without distortion (SIMPLE_PINHOLE, PINHOLE) is kept as it is
    and its images copied, as COLMAP does. Checked: every registered image undistorted, every
    point kept (OutputError otherwise). Returns (the model of ``sparse/``, the files written)."""
    import pycolmap

    folder = Path(folder)
    with pycolmap_log_level(1):  # not a line per image
        pycolmap.undistort_images(str(folder), str(model_dir), str(image_dir))
    source, dense = pycolmap.Reconstruction(str(model_dir)), pycolmap.Reconstruction(str(folder / "sparse"))
    names = sorted(source.images[i].name for i in source.reg_image_ids())
    if (sorted(dense.images[i].name for i in dense.reg_image_ids()) != names or dense.num_points3D() != source.num_points3D()
            or not all((folder / "images" / n).is_file() for n in names)):
        raise OutputError(f"COLMAP's undistortion did not write every registered image and point into {folder.name}/")
    write_colmap(dense, folder / "sparse" / "0")
    write_transforms(dense, folder, folder / "images")
    return dense, sorted(p for p in folder.rglob("*") if p.is_file())
