"""The model assembled from the chained triplets (sfm/chain.py), where COLMAP's incremental mapping
gives up: the chain's poses, a rendered forward-motion tube mapped from a folder and from a video
with the mapper's model withheld, and the reasons the report gives."""

from __future__ import annotations

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
pycolmap = pytest.importorskip("pycolmap")

from threeview.cameras import Camera  # noqa: E402
from threeview.render import procedural_texture  # noqa: E402
from threeview.sfm import ImageSet, SfmOptions, chain, sfm  # noqa: E402
from threeview.sfm import colmap as colmap_io  # noqa: E402
from threeview.sfm.synthetic import tube  # noqa: E402
from threeview.sfm.triplets import TripletEstimate  # noqa: E402
from threeview.synthetic import look_at, rotation_angle_deg  # noqa: E402

from helpers import write_video  # noqa: E402

SIZE = (256, 192)
N_FRAMES = 10
OPTIONS = dict(camera="single", camera_model="SIMPLE_PINHOLE", n_features=1000, max_size=None, mapper_threads=1, verbose=False)


def _in_frame(cameras, s, Q, T):
    """The cameras seen from the frame X' = s Q X + T (centres mapped, rotations turned)."""
    return tuple(Camera(c.focal_length, c.principal_point, c.R @ Q.T, -(c.R @ Q.T) @ (s * Q @ c.centre + T)) for c in cameras)


def test_chained_triplets_give_every_camera_up_to_one_similarity():
    """Each triplet in its own frame and scale: the chain maps them into the first one's; a
    triplet sharing one image with the chain brings nothing."""
    rng = np.random.default_rng(3)
    centres = [np.array([0.1 * np.sin(k), 0.05 * k, 0.3 * k]) for k in range(8)]
    truth = [Camera(500.0, np.array([160.0, 120.0]), look_at(c, c + np.array([0.1 * np.cos(k), 0.0, 3.0])), np.zeros(3)) for k, c in
             enumerate(centres)]
    truth = [c._replace(t=-c.R @ centre) for c, centre in zip(truth, centres)]

    def estimate(views, strength):
        Q = look_at(np.zeros(3), rng.normal(size=3), rng.uniform(-1, 1))
        return TripletEstimate(views, strength, cameras=_in_frame([truth[v] for v in views], rng.uniform(0.2, 5), Q, rng.normal(size=3)))

    estimates = [estimate((1, 2, 3), 90), estimate((0, 1, 2), 80), estimate((2, 3, 4), 70), estimate((4, 6, 7), 60),
                 TripletEstimate((3, 4, 5), 50)]  # one that was not initialised
    poses = chain.chain_poses(estimates)
    assert sorted(poses) == [0, 1, 2, 3, 4]
    # In the strongest triplet's frame: camera 1 there is its R and centre, up to that triplet's similarity.
    scale = np.linalg.norm(poses[2][1] - poses[1][1]) / np.linalg.norm(centres[2] - centres[1])
    for a in range(5):
        for b in range(a + 1, 5):
            assert rotation_angle_deg(poses[b][0] @ poses[a][0].T, truth[b].R @ truth[a].R.T) < 1e-6
            assert np.linalg.norm(poses[b][1] - poses[a][1]) == pytest.approx(scale * np.linalg.norm(centres[b] - centres[a]), rel=1e-9)


@pytest.fixture(scope="module")
def scene():
    return tube(N_FRAMES, SIZE, seed=1)


def _withheld(monkeypatch):
    """COLMAP's incremental mapping finds no model (as on a forward-moving endoscope)."""
    monkeypatch.setattr(colmap_io, "map_incremental", lambda *a, **k: (None, False))


def _rotation_errors(model, names, cameras):
    by = {im.name: im.cam_from_world().rotation.matrix() for im in model.images.values() if im.has_pose}
    return [rotation_angle_deg(by[names[k]] @ by[names[0]].T, cameras[k].R @ cameras[0].R.T) for k in range(1, len(names))]


@pytest.fixture(scope="module")
def folder_run(scene, tmp_path_factory):
    images, cameras = scene
    # An unrelated image: it overlaps none of the frames, so no model owes it a pose.
    stranger = cv2.resize(procedural_texture(np.random.default_rng(99), size=(512, 512)), SIZE)
    names = [f"frame{k:02d}.png" for k in range(N_FRAMES)]
    with pytest.MonkeyPatch.context() as mp:
        _withheld(mp)
        out = tmp_path_factory.mktemp("chain")
        result = sfm(ImageSet(list(images) + [stranger], names + ["stranger.png"]), out / "run",
                     SfmOptions(sequence=True, known_focal=cameras[0].focal_length, **OPTIONS))
    return result, names, out / "run"


def test_where_the_mapper_gives_up_the_chain_registers_every_frame_with_its_rotation(folder_run, scene):
    result, names, out = folder_run
    _, cameras = scene
    assert result.report["chain"]["registered_by_the_mapper"] == 0
    assert result.report["chain"]["kept"] and result.report["chain"]["registered_by_the_chain"] == N_FRAMES
    assert result.registered() == [True] * N_FRAMES + [False]
    assert max(_rotation_errors(result.model, names, cameras)) < 0.1
    assert result.mapped_focal_lengths()[:N_FRAMES] == [pytest.approx(cameras[0].focal_length)] * N_FRAMES  # held
    stranger = result.report["images"][-1]
    assert stranger["not_registered_because"].startswith("does not overlap the other images")
    assert pycolmap.Reconstruction(str(out / "colmap")).num_reg_images() == N_FRAMES


def test_a_frame_in_no_chained_triplet_is_registered_by_absolute_pose_or_said_why(folder_run, tmp_path, monkeypatch):
    result, names, out = folder_run
    last = N_FRAMES - 1
    triplets = [t for t in result.triplets if last not in t.views]
    ids = {v: v + 1 for v in range(len(result.names))}
    model, why = chain.map_from_triplets(result.graph, triplets, out / "database.db", out / "images", tmp_path / "a", ids, verbose=False)
    assert model.image(ids[last]).has_pose and why == {}
    monkeypatch.setattr(chain, "MIN_POSE_INLIERS", 10**6)
    model, why = chain.map_from_triplets(result.graph, triplets, out / "database.db", out / "images", tmp_path / "b", ids, verbose=False)
    assert ids[last] not in model.images
    assert list(why) == [names[last]]
    assert why[names[last]].startswith("absolute pose on the chain's points:") and why[names[last]].endswith("1000000 needed")


def test_a_videos_frames_between_keyframes_are_registered_on_the_chain_and_the_report_says_why_not(tmp_path, monkeypatch):
    # A quarter of the folder's motion a frame: about every third frame a keyframe.
    images, cameras = tube(16, SIZE, seed=1, step=0.03)
    path = write_video(tmp_path / "tube.avi", images, SIZE)
    _withheld(monkeypatch)
    result = sfm(path, tmp_path / "out", SfmOptions(known_focal=cameras[0].focal_length, **OPTIONS))
    frames = result.report["frames"]
    assert 3 <= sum(e["keyframe"] for e in frames) <= len(frames) // 2
    assert all(e["registered"] for e in frames)
    assert max(_rotation_errors(result.model, [e["name"] for e in frames], cameras)) < 0.2
    monkeypatch.setattr(chain, "MIN_POSE_INLIERS", 10**6)  # nothing registers by absolute pose: the keyframes alone
    result = sfm(path, tmp_path / "again", SfmOptions(known_focal=cameras[0].focal_length, **OPTIONS))
    for e in result.report["frames"]:
        assert e["registered"] == e["keyframe"]
        assert e["keyframe"] or e["not_registered_because"].startswith("absolute pose on the chain's points:")
