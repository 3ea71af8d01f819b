"""Several unrelated scenes in one folder: ``threeview sfm`` maps each connected part of the view
graph into a model of its own (``sfm.parts``), every image in the model of its own scene, the
models in COLMAP's layout of several models (``sparse/0``, ``sparse/1``) and each with its own
outputs for the next tools."""

from __future__ import annotations

import json
from itertools import combinations

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
pycolmap = pytest.importorskip("pycolmap")

from threeview.render import procedural_texture  # noqa: E402
from threeview.sfm import SfmOptions, sfm  # noqa: E402
from threeview.sfm.parts import connected_parts, mapping_parts  # noqa: E402
from threeview.sfm.synthetic import zoom_set  # noqa: E402
from threeview.sfm.viewgraph import ViewGraph  # noqa: E402
from threeview.synthetic import rotation_angle_deg  # noqa: E402

SIZE = (640, 480)  # as test_sfm.py's zoom set: smaller images determine no focal length to 1 %
#: Two renderings of the room corner with their own textures (the seed draws both the texture
#: and the cameras): nothing of one matches the other.
SCENES = {"a": (6, 1), "b": (5, 2)}  # name -> (views, seed)
OPTIONS = SfmOptions(n_features=3000, max_size=None, per_image=3, verbose=False, mapper_threads=1)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """A folder of both scenes' views and an unrelated image; the true cameras by name."""
    folder = tmp_path_factory.mktemp("photos")
    truth = {}
    for scene, (n, seed) in SCENES.items():
        images, cameras = zoom_set(n, SIZE, seed=seed)
        for k, (image, camera) in enumerate(zip(images, cameras)):
            name = f"{scene}{k}.png"
            cv2.imwrite(str(folder / name), image)
            truth[name] = camera
    stranger = cv2.resize(procedural_texture(np.random.default_rng(99), size=(512, 512)), SIZE)
    cv2.imwrite(str(folder / "stranger.png"), stranger)
    return folder, truth


@pytest.fixture(scope="module")
def run(scenes, tmp_path_factory):
    folder, _ = scenes
    out = tmp_path_factory.mktemp("sfm") / "out"
    return sfm(folder, out, OPTIONS), out


def test_each_scene_is_a_model_of_its_own_with_every_image_in_it(run, scenes):
    result, _ = run
    _, truth = scenes
    assert len(result.models) == 2 and result.model is result.models[0]
    for model, (scene, (n, _)) in zip(result.models, SCENES.items()):  # largest first: a's 6 views, then b's 5
        names = sorted(im.name for im in model.images.values() if im.has_pose)
        assert names == [f"{scene}{k}.png" for k in range(n)], names
        # Correct, not merely grouped: focal lengths and relative rotations against the truth.
        for im in model.images.values():
            f = model.cameras[im.camera_id].mean_focal_length()
            assert abs(f / truth[im.name].focal_length - 1) < 0.02, (im.name, f, truth[im.name].focal_length)
        rot = {im.name: im.cam_from_world().rotation.matrix() for im in model.images.values()}
        for a, b in combinations(names, 2):
            assert rotation_angle_deg(rot[b] @ rot[a].T, truth[b].R @ truth[a].R.T) < 0.5, (a, b)
    assert result.model_of() == [0] * 6 + [1] * 5 + [None]


def test_the_report_lists_each_model_with_its_images_and_says_why_an_image_is_in_none(run):
    result, out = run
    report = json.loads((out / "report.json").read_text())
    models = report["models"]
    assert [(m["model"], m["sparse"], m["colmap"]) for m in models] == [(0, "sparse/0", "colmap"), (1, "sparse/1", "models/1/colmap")]
    assert models[0]["images"] == [f"a{k}.png" for k in range(6)] and models[1]["images"] == [f"b{k}.png" for k in range(5)]
    assert all(m["seed_pair"] is not None and set(m["seed_pair"]["images"]) <= set(m["images"]) for m in models)
    assert report["registered"] == 11 and report["seed_pair"] == models[0]["seed_pair"]
    by_name = {e["name"]: e for e in report["images"]}
    assert by_name["b3.png"]["model"] == 1 and by_name["a0.png"]["model"] == 0
    assert "does not overlap" in by_name["stranger.png"]["not_registered_because"]


def test_every_model_is_written_in_colmaps_layout_with_its_own_outputs(run):
    result, out = run
    for k, model in enumerate(result.models):
        names = sorted(im.name for im in model.images.values() if im.has_pose)
        for folder in (out / "sparse" / str(k), out / ("colmap" if k == 0 else f"models/{k}/colmap")):
            assert sorted(pycolmap.Reconstruction(str(folder)).images[i].name for i in model.reg_image_ids()) == names
        top = out if k == 0 else out / "models" / str(k)
        transforms = json.loads((top / "transforms.json").read_text())
        assert sorted((top / f["file_path"]).resolve().name for f in transforms["frames"]) == names
        assert all((top / f["file_path"]).is_file() for f in transforms["frames"])
        assert (top / "points.ply").is_file() and (top / "reconstruction.html").is_file()
    assert sorted(p.name for p in (out / "sparse").iterdir()) == ["0", "1"]
    assert not [p for p in out.iterdir() if p.name.startswith("sparse-")]  # the parts' mapping folders are gone
    manifest = json.loads((out / "manifest.json").read_text())
    assert "models/1/colmap/images.bin" in {f["path"] for f in manifest["files"]}


def test_the_parts_are_the_graphs_components_and_one_part_maps_every_image():
    edges = {pair: None for pair in [(0, 1), (1, 2), (2, 3), (4, 5), (5, 6), (7, 8)]}
    graph = ViewGraph([(10, 10)] * 10, [None] * 10, edges, {})
    assert connected_parts(graph) == [[0, 1, 2, 3], [4, 5, 6], [7, 8], [9]]
    names = [f"{v}.png" for v in range(10)]
    parts = mapping_parts(graph, names, [[v] for v in range(10)])
    assert [(p.images, sorted(p.cameras), p.image_names) for p in parts] == [
        ((0, 1, 2, 3), [1, 2, 3, 4], ("0.png", "1.png", "2.png", "3.png")), ((4, 5, 6), [5, 6, 7], ("4.png", "5.png", "6.png"))]
    # One part large enough for a model: the mapper sees every image, as before parts existed.
    del edges[(4, 5)]
    (one,) = mapping_parts(graph, names, [list(range(10))])
    assert one.images == tuple(range(10)) and one.cameras == {1} and one.image_names is None
