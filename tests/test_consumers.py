"""The outputs the next tools read (threeview.consumers), read back with each consumer's own
conventions: nerfstudio's transforms.json projected as nerfstudio does (camera-to-world in
OpenGL axes, its intrinsics, OpenCV's distortion by cv2) onto the COLMAP model's observations,
and COLMAP's dense workspace read by pycolmap, its undistorted images checked pixel by pixel
against the pinhole projection of the points the distorted images showed."""

from __future__ import annotations

import json

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
pycolmap = pytest.importorskip("pycolmap")

from threeview.consumers import write_dense, write_transforms  # noqa: E402
from threeview.errors import InvalidInputError  # noqa: E402
from threeview.export import read_ply  # noqa: E402

SIZE = (320, 240)
#: COLMAP model -> (its parameters for a SIZE camera, the nerfstudio model it must become).
CAMERAS = {
    "SIMPLE_PINHOLE": ([300.0, 160.5, 120.25], "PINHOLE"),
    "PINHOLE": ([300.0, 306.0, 160.5, 120.25], "PINHOLE"),
    "SIMPLE_RADIAL": ([300.0, 160.5, 120.25, -0.12], "OPENCV"),
    "RADIAL": ([300.0, 160.5, 120.25, -0.12, 0.03], "OPENCV"),
    "OPENCV": ([300.0, 306.0, 158.5, 121.75, -0.12, 0.03, 0.002, -0.003], "OPENCV"),
    "SIMPLE_FISHEYE": ([200.0, 160.5, 120.25], "OPENCV_FISHEYE"),
    "FISHEYE": ([200.0, 204.0, 160.5, 120.25], "OPENCV_FISHEYE"),
    "SIMPLE_RADIAL_FISHEYE": ([200.0, 160.5, 120.25, 0.05], "OPENCV_FISHEYE"),
    "RADIAL_FISHEYE": ([200.0, 160.5, 120.25, 0.05, -0.01], "OPENCV_FISHEYE"),
    "OPENCV_FISHEYE": ([200.0, 204.0, 158.5, 121.75, 0.05, -0.01, 0.004, -0.002], "OPENCV_FISHEYE"),
}
#: nerfstudio's applied_transform (process_data/colmap_utils.colmap_to_json), written out.
NERFSTUDIO_WORLD = [[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0]]


def look_at(centre, target=np.zeros(3)):
    """cam_from_world (R, t) of a COLMAP camera at ``centre`` looking at ``target`` (y down)."""
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.array([x, np.cross(z, x), z])
    return R, -R @ centre


def hand_model(cameras, n_images=4, unregistered=0, n_points=60, spread=0.7, seed=0):
    """A pycolmap.Reconstruction of ``n_images`` cameras on an arc around a cloud (a cube of half
    side ``spread``, 4 away), the cameras
    ``[(model, params)]`` given to the images in turn, every point seen by every image at
    COLMAP's own projection (exact observations), and ``unregistered`` images without a pose."""
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-spread, spread, size=(n_points, 3))
    model = pycolmap.Reconstruction()
    for c, (name, params) in enumerate(cameras):
        model.add_camera_with_trivial_rig(pycolmap.Camera(model=name, width=SIZE[0], height=SIZE[1], params=params, camera_id=c + 1))
    tracks = [[] for _ in xyz]
    for k in range(n_images + unregistered):
        cid = k % len(cameras) + 1
        angle = 0.8 * k / max(n_images - 1, 1) - 0.4
        R, t = look_at(np.array([4 * np.sin(angle), -0.6 + 0.3 * k, -4 * np.cos(angle)]))
        uv = np.asarray(model.cameras[cid].img_from_cam(xyz @ R.T + t))
        image = pycolmap.Image(name=f"v{k}.png", keypoints=uv, camera_id=cid, image_id=k + 1)
        if k >= n_images:
            model.add_image_with_trivial_frame(image)
            continue
        model.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(R), t))
        for n in range(len(xyz)):
            tracks[n].append(pycolmap.TrackElement(k + 1, n))
    for n, p in enumerate(xyz):
        model.add_point3D(p, pycolmap.Track(tracks[n]), rng.integers(0, 255, 3).astype(np.uint8))
    return model


def nerfstudio_projection(meta: dict, frame: dict, xyz: np.ndarray):
    """Pixels of COLMAP world points ``xyz`` in ``frame`` as nerfstudio sees them: into its world
    by ``applied_transform``, into the camera by the inverse of the OpenGL camera-to-world,
    whose rays are (x, -y, -1) in OpenCV's axes, then OpenCV's distortion. Also the points'
    depths along the camera's -z (positive in front)."""
    cam = {**meta, **frame}
    applied = np.array(meta["applied_transform"])
    world = xyz @ applied[:, :3].T + applied[:, 3]
    c2w = np.array(frame["transform_matrix"])
    assert np.allclose(c2w[3], [0, 0, 0, 1]) and np.isclose(np.linalg.det(c2w[:3, :3]), 1.0)
    gl = (world - c2w[:3, 3]) @ c2w[:3, :3]
    K = np.array([[cam["fl_x"], 0, cam["cx"]], [0, cam["fl_y"], cam["cy"]], [0, 0, 1]])
    opencv = gl * [1.0, -1.0, -1.0]
    if meta["camera_model"] == "OPENCV_FISHEYE":
        d = np.array([cam.get(k, 0.0) for k in ("k1", "k2", "k3", "k4")])
        uv = cv2.fisheye.projectPoints(opencv.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, d)[0]
    else:
        d = np.array([cam.get(k, 0.0) for k in ("k1", "k2", "p1", "p2")])
        uv = cv2.projectPoints(opencv, np.zeros(3), np.zeros(3), K, d)[0]
    return uv.reshape(-1, 2), -gl[:, 2]


def check_projections(model, folder):
    """Every registered image's observations reproduced from transforms.json to 1e-6 px."""
    meta = json.loads((folder / "transforms.json").read_text())
    assert meta["applied_transform"] == NERFSTUDIO_WORLD and meta["ply_file_path"] == "sparse_pc.ply"
    frames = {f["colmap_im_id"]: f for f in meta["frames"]}
    assert sorted(frames) == sorted(model.reg_image_ids())
    for image_id, frame in frames.items():
        observed = [(p.xy, model.points3D[p.point3D_id].xyz) for p in model.images[image_id].points2D if p.has_point3D()]
        uv, depth = nerfstudio_projection(meta, frame, np.array([x for _, x in observed]))
        assert (depth > 0).all()
        assert np.abs(uv - np.array([xy for xy, _ in observed])).max() < 1e-6
    return meta


@pytest.mark.parametrize("colmap_model", list(CAMERAS))
def test_transforms_json_projects_the_points_onto_their_observations(colmap_model, tmp_path):
    params, nerfstudio_model = CAMERAS[colmap_model]
    model = hand_model([(colmap_model, params)])
    write_transforms(model, tmp_path, tmp_path / "images")
    meta = check_projections(model, tmp_path)
    # One camera: nerfstudio's model and every intrinsic at the top level, none in the frames.
    assert meta["camera_model"] == nerfstudio_model and (meta["w"], meta["h"]) == SIZE
    assert not {"fl_x", "cx", "k1", "w"} & set(meta["frames"][0])
    want = {"PINHOLE": set(), "OPENCV": {"k1", "k2", "p1", "p2"}, "OPENCV_FISHEYE": {"k1", "k2", "k3", "k4"}}[nerfstudio_model]
    assert set(meta) - {"camera_model", "w", "h", "fl_x", "fl_y", "cx", "cy", "frames", "applied_transform", "ply_file_path"} == want
    # nerfstudio's points: the model's, in its world frame (float32 PLY).
    xyz, rgb = read_ply(tmp_path / "sparse_pc.ply")
    points = list(model.points3D.values())
    world = np.array(NERFSTUDIO_WORLD, float)[:, :3]
    assert np.allclose(xyz, np.array([p.xyz for p in points]) @ world.T, atol=1e-6)
    assert (rgb == np.array([p.color for p in points])).all()


def test_cameras_that_differ_go_into_the_frames_and_the_paths_are_relative(tmp_path):
    """Three cameras (a pinhole one among radial-tangential ones: OPENCV without distortion) and
    an image without a pose: per-frame intrinsics, registered images only, each file_path
    leading from the transforms.json's folder to the image."""
    photos, out = tmp_path / "photos", tmp_path / "out"
    photos.mkdir()
    out.mkdir()
    model = hand_model([("SIMPLE_RADIAL", CAMERAS["SIMPLE_RADIAL"][0]), ("OPENCV", CAMERAS["OPENCV"][0]),
                        ("SIMPLE_PINHOLE", CAMERAS["SIMPLE_PINHOLE"][0])], n_images=5, unregistered=1)
    for im in model.images.values():
        cv2.imwrite(str(photos / im.name), np.zeros((SIZE[1], SIZE[0]), np.uint8))
    write_transforms(model, out, photos)
    meta = check_projections(model, out)
    assert meta["camera_model"] == "OPENCV" and "fl_x" not in meta and "k1" not in meta
    pinhole = [f for f in meta["frames"] if model.images[f["colmap_im_id"]].camera_id == 3]
    assert pinhole and all(f["k1"] == f["k2"] == f["p1"] == f["p2"] == 0.0 for f in pinhole)
    assert [f["file_path"] for f in meta["frames"]] == [f"../photos/v{k}.png" for k in range(5)]
    assert all((out / f["file_path"]).resolve() == (photos / f"v{k}.png").resolve() for k, f in enumerate(meta["frames"]))


@pytest.mark.parametrize("cameras, named", [
    ([("FULL_OPENCV", [300, 300, 160, 120, -0.1, 0.01, 0, 0, 0.001, 0.1, 0, 0])], "FULL_OPENCV"),
    ([("FOV", [300, 300, 160, 120, 0.9])], "FOV"),
    ([("OPENCV", CAMERAS["OPENCV"][0]), ("OPENCV_FISHEYE", CAMERAS["OPENCV_FISHEYE"][0])], "fisheye and perspective"),
])
def test_a_camera_nerfstudio_cannot_express_is_refused_before_anything_is_written(cameras, named, tmp_path):
    with pytest.raises(InvalidInputError, match=named) as err:
        write_transforms(hand_model(cameras), tmp_path, tmp_path)
    assert err.value.argument == "camera_model" and not list(tmp_path.iterdir())


def camera_values(model):
    return [(c.model.name, c.width, c.height, list(c.params)) for c in model.cameras.values()]


def blobs(size, centres, sigma=1.5):
    """A grey image of Gaussian dots at ``centres`` (COLMAP pixels: the first pixel's centre at 0.5)."""
    j, i = np.meshgrid(np.arange(size[0]) + 0.5, np.arange(size[1]) + 0.5)
    image = np.zeros((size[1], size[0]))
    for x, y in centres:
        image += np.exp(-((j - x) ** 2 + (i - y) ** 2) / (2 * sigma**2))
    return np.clip(240 * image, 0, 255).astype(np.uint8)


def centroid(image, near, radius=5):
    """The intensity centroid (COLMAP pixels) of the dot within ``radius`` of ``near``."""
    x0, y0 = int(near[0]), int(near[1])
    patch = image[y0 - radius: y0 + radius + 1, x0 - radius: x0 + radius + 1].astype(float)
    j, i = np.meshgrid(np.arange(x0 - radius, x0 + radius + 1) + 0.5, np.arange(y0 - radius, y0 + radius + 1) + 0.5)
    return np.array([(patch * j).sum(), (patch * i).sum()]) / patch.sum()


@pytest.mark.parametrize("colmap_model", ["SIMPLE_RADIAL", "OPENCV", "OPENCV_FISHEYE"])
def test_the_dense_workspace_is_pinhole_and_its_images_show_the_points_where_the_pinhole_model_puts_them(colmap_model, tmp_path):
    """Dots drawn where the distorted cameras see a few points; after COLMAP's undistortion each
    dot sits where the PINHOLE camera of dense/sparse projects its point (to 0.1 px, a fifth of
    a half-pixel slip), the images have their cameras' sizes, and the image without a pose is
    left out."""
    model = hand_model([(colmap_model, CAMERAS[colmap_model][0])], n_images=3, unregistered=1, n_points=40, spread=1.5, seed=1)
    model.write_binary(str(tmp_path))  # the model folder write_dense reads, as sfm's colmap/
    photos = tmp_path / "photos"
    photos.mkdir()
    shown = {}  # per image the points whose dot is whole and alone: inside by 8 px, 12 px from any other
    for im in model.images.values():
        xy = np.array([p.xy for p in im.points2D])  # the distorted projections
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=2) + 1e9 * np.eye(len(xy))
        inside = (xy >= 8).all(axis=1) & (xy <= np.array(SIZE) - 8).all(axis=1)
        shown[im.name] = {p.point3D_id for p, ok in zip(im.points2D, inside & (gaps.min(axis=1) > 12)) if ok}
        cv2.imwrite(str(photos / im.name), blobs(SIZE, xy))
    dense, files = write_dense(tmp_path, photos, tmp_path / "dense")
    back = pycolmap.Reconstruction(str(tmp_path / "dense" / "sparse"))
    assert {c.model.name for c in back.cameras.values()} == {"PINHOLE"} and back.num_reg_images() == 3
    gaussian_splatting = pycolmap.Reconstruction(str(tmp_path / "dense" / "sparse" / "0"))  # where its reader looks
    assert camera_values(gaussian_splatting) == camera_values(back)
    assert gaussian_splatting.num_points3D() == back.num_points3D()
    assert sorted(p.name for p in (tmp_path / "dense" / "images").iterdir()) == ["v0.png", "v1.png", "v2.png"]
    assert tmp_path / "dense" / "transforms.json" in files and all(p.is_file() for p in files)
    slips = []
    for im in back.images.values():
        cam = back.cameras[im.camera_id]
        image = cv2.imread(str(tmp_path / "dense" / "images" / im.name), cv2.IMREAD_GRAYSCALE)
        assert image.shape == (cam.height, cam.width)
        fx, fy, cx, cy = cam.params
        pose = im.cam_from_world()
        for p in (p for p in im.points2D if p.point3D_id in shown.get(im.name, ())):
            X = pose.rotation.matrix() @ back.points3D[p.point3D_id].xyz + np.asarray(pose.translation)
            uv = np.array([fx * X[0] / X[2] + cx, fy * X[1] / X[2] + cy])
            if 8 <= uv[0] <= cam.width - 8 and 8 <= uv[1] <= cam.height - 8:
                slips.append(np.linalg.norm(centroid(image, uv) - uv))
    assert len(slips) >= 20 and max(slips) < 0.1, (len(slips), max(slips))
    meta = json.loads((tmp_path / "dense" / "transforms.json").read_text())
    assert meta["camera_model"] == "PINHOLE" and {f["file_path"] for f in meta["frames"]} == {f"images/v{k}.png" for k in range(3)}
