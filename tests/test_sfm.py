"""threeview sfm / calibrate end to end on a small rendered zoom set (every view its own focal
length), its executors, database, mapping and reports, and bad input (the self-calibration's
rules and the EXIF reading: test_sfm_calibration.py)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
pycolmap = pytest.importorskip("pycolmap")

from threeview.errors import InvalidInputError  # noqa: E402
from threeview.features import Features, detect  # noqa: E402
from threeview.render import procedural_texture  # noqa: E402
from threeview.sfm import ImageSet, SfmOptions, calibrate, read_inputs, sfm  # noqa: E402
from threeview.sfm.calibration import DEFAULT_FOCAL_FACTOR  # noqa: E402
from threeview.sfm.synthetic import zoom_set  # noqa: E402

from helpers import colmap_database, write_video  # noqa: E402

SIZE = (640, 480)  # at 320 x 240 no focal length is determined to 1 % (the verdict, issue 29)
N_VIEWS = 6


@pytest.fixture(scope="module")
def zoom():
    images, cameras = zoom_set(N_VIEWS, SIZE, seed=1)
    return images, cameras


OPTIONS = SfmOptions(n_features=3000, max_size=None, per_image=3, verbose=False)


@pytest.fixture(scope="module")
def image_set(zoom):
    images, _ = zoom
    # An unrelated image: it overlaps none of the others.
    stranger = cv2.resize(procedural_texture(np.random.default_rng(99), size=(512, 512)), SIZE)
    return ImageSet(list(images) + [stranger], [f"view{k}.png" for k in range(N_VIEWS)] + ["stranger.png"])


@pytest.fixture(scope="module")
def run(image_set, tmp_path_factory):
    out = tmp_path_factory.mktemp("sfm")
    return sfm(image_set, out, OPTIONS), out


def test_sfm_registers_every_view_with_its_focal_length(run, zoom):
    result, _ = run
    _, cameras = zoom
    registered = result.registered()
    assert all(registered[:N_VIEWS])
    mapped = result.mapped_focal_lengths()
    for k, cam in enumerate(cameras):
        assert abs(mapped[k] / cam.focal_length - 1) < 0.02, (k, mapped[k], cam.focal_length)
    determined = [c for c in result.calibrations[:N_VIEWS] if c.determined]
    assert len(determined) >= N_VIEWS - 1
    # The report says per image what its mapped focal length rests on.
    for entry, cal in zip(result.report["images"][:N_VIEWS], result.calibrations):
        source = entry["mapped"]["focal_length_source"]
        assert source.startswith("self-calibrated") if cal.determined else source.startswith("not determined"), source
    for cal in determined:
        truth = cameras[cal.images[0]].focal_length
        assert abs(cal.focal_length / truth - 1) < 0.05, (cal.images, cal.focal_length, truth)


def test_sfm_says_which_image_does_not_overlap_and_why(run):
    result, out = run
    assert not result.registered()[N_VIEWS]
    report = json.loads((out / "report.json").read_text())
    entry = report["images"][N_VIEWS]
    assert entry["name"] == "stranger.png" and not entry["registered"]
    assert "does not overlap" in entry["not_registered_because"]
    assert not report["cameras"][N_VIEWS]["determined"]
    assert report["cameras"][N_VIEWS]["prior_for_mapping"] == pytest.approx(DEFAULT_FOCAL_FACTOR * max(SIZE))
    # The seed: two images of a reliable triplet whose points' angle passes COLMAP's relaxed check.
    assert report["seed_pair"]["model_started_from_it"]
    seed = report["seed_pair"]["images"]
    seeded = [t for t in report["triplets"] if t["reliable"] and set(seed) <= set(t["images"])]
    assert "stranger.png" not in seed and seeded
    pair = sorted(seeded[0]["images"].index(n) for n in seed)
    assert seeded[0]["pair_triangulation_angle_deg"][[[0, 1], [0, 2], [1, 2]].index(pair)] >= 4.0


def test_sfm_model_loads_in_pycolmap(run):
    _, out = run
    model = pycolmap.Reconstruction(str(out / "colmap"))
    assert model.num_reg_images() == N_VIEWS
    assert model.num_points3D() > 100
    for name in ("points.ply", "reconstruction.html", "focal_estimates.png", "report.json"):
        assert (out / name).stat().st_size > 0
    # Each camera is named with its mapped model and params (the lens's distortion).
    cam = next(iter(model.cameras.values()))
    assert f'"camera 0 ({cam.model.name} ' in (out / "reconstruction.html").read_text()


def test_a_two_process_cluster_gives_the_serial_view_graph_triplets_and_calibrations(run, image_set, tmp_path):
    from dataclasses import asdict

    from distributed import get_task_stream

    from threeview.executor import Executor

    serial, serial_out = run
    with Executor(workers=2, dashboard_address=None) as cluster, get_task_stream(client=cluster.client) as stream:
        spread = sfm(image_set, tmp_path, OPTIONS, executor=cluster)
        workers = set(cluster.client.scheduler_info()["workers"])
    ran = {(task["key"].split("-")[0], task["worker"]) for task in stream.data}
    assert {k for k, _ in ran} == {"features", "matching", "triplet"} and {w for _, w in ran} == workers  # every stage, both workers
    assert spread.graph.tried == serial.graph.tried and spread.graph.edges.keys() == serial.graph.edges.keys()
    for key, edge in serial.graph.edges.items():
        assert np.array_equal(spread.graph.edges[key].F, edge.F) and np.array_equal(spread.graph.edges[key].inliers, edge.inliers)
    assert len(spread.triplets) == len(serial.triplets) > 3
    np.testing.assert_equal([asdict(t) for t in spread.triplets], [asdict(t) for t in serial.triplets])
    np.testing.assert_equal([asdict(c) for c in spread.calibrations], [asdict(c) for c in serial.calibrations])
    assert not (tmp_path / ".features").exists() and not (serial_out / ".features").exists()


def test_a_seeded_mapping_short_of_the_registrable_images_also_tries_colmaps_own_starts(run, tmp_path, monkeypatch):
    """Asked for one image more than the seeded model can register, ``map_incremental`` also
    runs COLMAP's own starts (multiple models) and keeps the largest model, in ``out/0``."""
    from threeview.sfm import colmap as colmap_io

    _, out = run
    calls, mapping = [], pycolmap.incremental_mapping

    def counted(database, image_dir, folder, opts):
        calls.append(opts.multiple_models)
        # A seed pair COLMAP cannot start from is retried a few times, not its default 200.
        assert opts.init_num_trials == (colmap_io.SEEDED_INIT_TRIALS if not opts.multiple_models else 200)
        return mapping(database, image_dir, folder, opts)

    monkeypatch.setattr(pycolmap, "incremental_mapping", counted)
    model, seeded = colmap_io.map_incremental(out / "database.db", out / "images", tmp_path / "sparse", init_pair=(1, 2),
                                              registrable=N_VIEWS + 1, verbose=False)
    assert calls == [False, True] and seeded  # COLMAP's own starts registered no more
    assert model.num_reg_images() == N_VIEWS
    # The stranger image (no matches) as a seed: COLMAP's own starts take over.
    calls.clear()
    stranger = pycolmap.Database.open(str(out / "database.db"))
    try:
        ids = {im.name: im.image_id for im in stranger.read_all_images()}
    finally:
        stranger.close()
    fallback, seeded = colmap_io.map_incremental(out / "database.db", out / "images", tmp_path / "fallback",
                                                 init_pair=(ids["stranger.png"], ids["view0.png"]), registrable=N_VIEWS, verbose=False)
    assert calls == [False, True] and fallback.num_reg_images() == N_VIEWS and not seeded
    shutil.rmtree(tmp_path / "fallback")
    assert [p.name for p in tmp_path.iterdir()] == ["sparse"] and [p.name for p in (tmp_path / "sparse").iterdir()] == ["0"]
    assert pycolmap.Reconstruction(str(tmp_path / "sparse" / "0")).num_reg_images() == N_VIEWS


def _sampson(F, a, b):
    xa, xb = np.c_[a, np.ones(len(a))], np.c_[b, np.ones(len(b))]
    Fa, Ftb = xa @ F.T, xb @ F
    return np.einsum("ij,ij->i", xb, Fa) ** 2 / (Fa[:, 0] ** 2 + Fa[:, 1] ** 2 + Ftb[:, 0] ** 2 + Ftb[:, 1] ** 2)


def test_database_keypoints_and_fs_are_in_colmap_pixels(run):
    """The database holds the keypoints and F's converted together (threeview.export): each
    inlier's epipolar residual there is the one threeview measured."""
    result, out = run
    detected = {}
    for i in {v for pair in result.graph.edges for v in pair}:
        img = cv2.imread(str(out / "images" / result.names[i]))
        detected[i] = detect(img, n_features=OPTIONS.n_features, max_size=OPTIONS.max_size, contrast_threshold=OPTIONS.contrast_threshold).keypoints
    db = pycolmap.Database.open(str(out / "database.db"))
    try:
        checked = 0
        for (i, j), edge in result.graph.edges.items():
            tvg = db.read_two_view_geometry(i + 1, j + 1)
            kp_i, kp_j = (np.asarray(db.read_keypoints(v + 1), np.float64)[:, :2] for v in (i, j))
            inl = edge.inlier_matches
            assert np.allclose(kp_i[inl[:, 0]], detected[i][inl[:, 0]] + 0.5, atol=1e-3)
            ours = _sampson(edge.F, result.graph.features[i].keypoints[inl[:, 0]], result.graph.features[j].keypoints[inl[:, 1]])
            theirs = _sampson(np.asarray(tvg.F), kp_i[inl[:, 0]], kp_j[inl[:, 1]])
            assert np.allclose(theirs, ours, atol=1e-3), (i, j)
            checked += 1
    finally:
        db.close()
    assert checked >= N_VIEWS


def test_calibrate_writes_priors_into_a_pycolmap_database(zoom, tmp_path):
    images, cameras = zoom
    names = [f"view{k}.png" for k in range(N_VIEWS)]
    db = colmap_database(tmp_path, names, images, "SIMPLE_PINHOLE", pycolmap.CameraMode.PER_IMAGE)
    # One camera with a prior of its own (as COLMAP sets from EXIF): 3 % off its truth.
    database = pycolmap.Database.open(str(db))
    try:
        own = database.read_all_cameras()[0]
        own_name = next(im.name for im in database.read_all_images() if im.camera_id == own.camera_id)
        own.params = [1.03 * cameras[names.index(own_name)].focal_length, *own.params[1:]]
        own.has_prior_focal_length = True
        database.update_camera(own)
    finally:
        database.close()
    cals, _, read_names, camera_ids, _ = calibrate(db, verbose=False)
    assert sorted(read_names) == names and len(cals) == N_VIEWS  # COLMAP numbers images as its threads finish them
    database = pycolmap.Database.open(str(db))
    try:
        written = {c.camera_id: c for c in database.read_all_cameras()}
    finally:
        database.close()
    for cal, cid in zip(cals, camera_ids):
        assert written[cid].has_prior_focal_length
        assert written[cid].params[0] == pytest.approx(cal.prior)
    # The same triplets on a two-process cluster, from the database's features written beside it for the run.
    from threeview.executor import Executor

    with Executor(workers=2, dashboard_address=None) as cluster:
        spread, *_ = calibrate(db, verbose=False, write=False, executor=cluster)
    assert [(c.focal_length, c.rel_std, c.determined) for c in spread] == [(c.focal_length, c.rel_std, c.determined) for c in cals]
    assert not any(p.name.startswith("threeview-features-") for p in tmp_path.iterdir())
    mine = cals[camera_ids.index(own.camera_id)]
    assert mine.image_prior == pytest.approx(own.params[0])
    if mine.determined:
        assert "database's prior focal length is" in mine.statement
    else:
        assert mine.prior == pytest.approx(own.params[0]) and "database's prior" in mine.prior_source
    good = [c for c in cals if c.determined]
    assert len(good) >= N_VIEWS // 2
    for cal in good:
        truth = cameras[names.index(read_names[cal.images[0]])].focal_length
        assert abs(cal.focal_length / truth - 1) < 0.05, (cal.images, cal.focal_length, truth)


def test_cli_sfm_and_calibrate_report_bad_input(tmp_path, capsys):
    from threeview.cli import main

    assert main(["sfm", str(tmp_path / "missing"), "-o", str(tmp_path / "out")]) == 2
    assert "no such folder, video or image files" in capsys.readouterr().err
    assert main(["sfm", str(tmp_path), "-o", str(tmp_path / "out"), "--workers", "-1"]) == 2
    assert "invalid workers: -1" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path / "missing.db")]) == 2
    assert "invalid database" in capsys.readouterr().err


def _wipe(n_frames=24, size=(160, 120), n_textures=3):
    """A static camera whose view is replaced, left to right, by one texture after another: no
    parallax at all, the overlap with earlier frames falling to nothing."""
    rng = np.random.default_rng(3)
    textures = [cv2.resize(procedural_texture(rng, size=(256, 256)), size) for _ in range(n_textures)]
    per_wipe = n_frames // (n_textures - 1)
    frames = []
    for k in range(n_frames):
        t, step = divmod(k, per_wipe)
        img = textures[t].copy()
        edge = round(size[0] * step / per_wipe)
        img[:, :edge] = textures[t + 1][:, :edge]
        frames.append(img)
    return frames


def test_keyframes_follow_the_overlap_where_the_parallax_stays_small():
    from threeview.sfm.inputs import KEYFRAME_OVERLAP, KEYFRAME_PARALLAX, select_keyframes, track

    grey = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in _wipe()]
    keep = select_keyframes(grey)
    assert keep[0] == 0 and len(keep) >= 3
    diagonal = np.hypot(*grey[0].shape)
    for a, b in zip(keep, keep[1:] + [len(grey)]):
        # Each keyframe: the first frame whose overlap with the previous one fell below the fraction.
        for n in range(a + 1, b):
            flow, tracked = track(grey[a], grey[n])
            assert tracked >= KEYFRAME_OVERLAP and flow <= KEYFRAME_PARALLAX * diagonal, (a, n, flow, tracked)
        if b < len(grey):
            assert track(grey[a], grey[b])[1] < KEYFRAME_OVERLAP, (a, b)


def test_a_static_camera_with_a_changing_view_is_still_no_motion(tmp_path):
    path = tmp_path / "wipe.avi"
    write_video(path, _wipe(), (160, 120))
    with pytest.raises(InvalidInputError, match="no motion"):
        read_inputs(path)


def test_slow_video_registers_every_frame_and_writes_its_tum_trajectory(tmp_path):
    from threeview.sfm.synthetic import walk

    # About 1.5 px of motion a frame: the 1 % parallax (3.2 px) keeps about every other frame.
    images, cameras = walk(16, (256, 192), seed=2)
    path = tmp_path / "walk.avi"
    write_video(path, images, (256, 192), fps=5)
    result = sfm(path, tmp_path / "out", SfmOptions(n_features=1500, max_size=None, verbose=False))
    n_keyframes = len(result.names)
    assert 3 <= n_keyframes < len(images)
    assert len(result.calibrations) == 1 and result.camera_of == [0] * n_keyframes
    assert all(result.registered())
    mapped = [f for f in result.mapped_focal_lengths() if f is not None]
    assert abs(np.median(mapped) / cameras[0].focal_length - 1) < 0.03
    frames = result.report["frames"]
    assert [e["frame"] for e in frames] == list(range(len(images)))
    assert sum(e["keyframe"] for e in frames) == n_keyframes and all(e["registered"] for e in frames)
    assert result.report["frames_registered"] == len(images)
    # Every frame is matched within the sequential window, frames between keyframes with each
    # other too (not only with their nearest keyframes): consecutive frames share an F.
    db = pycolmap.Database.open(str(tmp_path / "out" / "database.db"))
    try:
        id_of = {im.name: im.image_id for im in db.read_all_images()}
        has_f = lambda a, b: db.exists_two_view_geometry(id_of[a["name"]], id_of[b["name"]])  # noqa: E731
        assert all(has_f(a, b) for a, b in zip(frames, frames[1:]))
        between = [e for e in frames if not e["keyframe"]]
        assert any(has_f(a, b) for a, b in zip(between, between[1:]))
    finally:
        db.close()
    # The frames between keyframes have poses like the keyframes': relative rotations to the truth.
    by = {im.name: im for im in result.model.images.values() if im.has_pose}
    R = [by[e["name"]].cam_from_world().rotation.matrix() for e in frames]
    from threeview.synthetic import rotation_angle_deg

    errors = [rotation_angle_deg(R[k] @ R[0].T, cameras[k].R @ cameras[0].R.T) for k in range(1, len(images))]
    assert max(errors) < 0.5, errors
    rows = [line.split() for line in (tmp_path / "out" / "trajectory_tum.txt").read_text().splitlines() if not line.startswith("#")]
    assert len(rows) == len(images) and all(len(r) == 8 for r in rows)
    stamps = [float(r[0]) for r in rows]
    assert stamps == sorted(stamps) and stamps[1] == pytest.approx(0.2)
    assert len(pycolmap.Reconstruction(str(tmp_path / "out" / "colmap")).images) >= len(images)


def test_a_focal_length_drifted_out_of_range_by_bundle_adjustment_is_flagged():
    from threeview.sfm.calibration import CameraCalibration
    from threeview.sfm.run import flag_drift

    model = pycolmap.Reconstruction()
    for cid, focal in ((1, 1000.0), (2, 30000.0), (3, 30000.0)):
        model.add_camera_with_trivial_rig(pycolmap.Camera(model="SIMPLE_PINHOLE", width=1920, height=1080,
                                                          params=[focal, 960.0, 540.0], camera_id=cid))
    cals = [CameraCalibration([0], 1200.0, 0.4, False), CameraCalibration([1], 1200.0, 0.4, False),
            CameraCalibration([2], 1200.0, 0.4, True)]
    before = [c.statement for c in cals]
    flag_drift(model, cals, held=set())
    # Within the plausible range, or determined: as it was; 30,000 px undetermined: suspect.
    assert cals[0].drift is None and cals[2].drift is None and [cals[0].statement, cals[2].statement] == before[::2]
    assert cals[1].drift.mapped == 30000.0 and cals[1].statement.startswith(before[1])
    assert "moved it to 30000 px (15.6 x the image size, 8 standard deviations" in cals[1].statement and "suspect" in cals[1].statement
    cals[1].drift = None
    flag_drift(model, cals, held={2})
    assert cals[1].drift is None and cals[1].statement == before[1]


def test_a_determined_focal_length_that_the_mapping_moves_beyond_its_uncertainty_is_taken_back():
    from threeview.sfm.calibration import CameraCalibration, Estimate
    from threeview.sfm.run import flag_disagreement, mapped_focal_source

    model = pycolmap.Reconstruction()
    # A long lens self-calibrated at a fifth of its focal length, mapped back near the truth;
    # a small move within its uncertainty; one beyond 3 sigma but under 2 %; one held.
    for cid, focal in ((1, 1728.0), (2, 1003.0), (3, 1015.0), (4, 1500.0)):
        model.add_camera_with_trivial_rig(pycolmap.Camera(model="SIMPLE_PINHOLE", width=1024, height=768,
                                                          params=[focal, 512.0, 384.0], camera_id=cid))
    used = [Estimate((0, 1, 2), 355.0, 0.006, True, used=True)] * 6
    cals = [CameraCalibration([0], 355.1, 0.0064, True, estimates=used)] + [
        CameraCalibration([v], 1000.0, 0.003, True, estimates=used[:2]) for v in (1, 2, 3)]
    flag_disagreement(model, cals, held={4})
    assert not cals[0].determined and cals[0].disagreement.mapped == 1728.0
    assert "bundle adjustment moved it to 1728.0 px (+386.6 %" in cals[0].statement and "not determined" in cals[0].statement
    assert "beyond its uncertainty" in mapped_focal_source(cals[0], known=False, held=False)
    assert all(c.determined and c.disagreement is None for c in cals[1:])


def test_focal_plot_survives_singular_uncertainties(tmp_path):
    from threeview.sfm.calibration import CameraCalibration, Estimate
    from threeview.sfm.outputs import plot_focal_estimates

    estimates = [Estimate((0, 1, 2), 3.8e5, 1.5e4, False, True), Estimate((0, 1, 2), 700.0, float("inf"), False, True)]
    cals = [CameraCalibration([0], 763.0, 0.16, False, estimates=estimates), CameraCalibration([1], None, None, False)]
    assert plot_focal_estimates(tmp_path / "f.png", ["a", "b"], cals).stat().st_size > 0


def _look_at(centre, target):
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.array([x, np.cross(z, x), z])
    return R, -R @ centre


def _mapped_model(focal_lengths, true_pp, size=(640, 480), seed=0):
    """A pycolmap model of a ring of cameras around a cloud, mapped with the principal point at
    the image centre while the images were taken with ``true_pp`` (threeview pixels)."""
    from threeview.export import to_colmap_pixels

    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-1, 1, size=(400, 3))
    model = pycolmap.Reconstruction()
    tracks = [[] for _ in xyz]
    for k, f in enumerate(focal_lengths):
        angle = 1.2 * k / len(focal_lengths) - 0.6
        R, t = _look_at(np.array([4 * np.sin(angle), 1.5 * np.cos(3 * angle), -4 * np.cos(angle)]), np.zeros(3))
        cam_pts = xyz @ R.T + t
        uv = f * cam_pts[:, :2] / cam_pts[:, 2:] + np.asarray(true_pp) + rng.normal(scale=0.3, size=(len(xyz), 2))
        centre = to_colmap_pixels([(size[0] - 1) / 2, (size[1] - 1) / 2])
        model.add_camera_with_trivial_rig(pycolmap.Camera(model="SIMPLE_PINHOLE", width=size[0], height=size[1],
                                                          params=[f, *centre], camera_id=k + 1))
        model.add_image_with_trivial_frame(pycolmap.Image(name=f"v{k}", keypoints=to_colmap_pixels(uv), camera_id=k + 1, image_id=k + 1),
                                           pycolmap.Rigid3d(pycolmap.Rotation3d(R), t))
        for n in range(len(xyz)):
            tracks[n].append(pycolmap.TrackElement(k + 1, n))
    for n, p in enumerate(xyz):
        model.add_point3D(p, pycolmap.Track(tracks[n]), np.zeros(3, np.uint8))
    return model


def test_the_principal_point_of_one_camera_is_estimated_and_shared():
    """Eight images with one focal length, taken with the principal point 20 px off the centre:
    the final bundle adjustment recovers it, shared by all; with focal lengths unlike each
    other it is held at the centre, and the report says why."""
    from threeview.export import from_colmap_pixels
    from threeview.sfm.colmap import estimate_principal_points

    true_pp = np.array([335.5, 227.5])
    model = _mapped_model([500.0] * 8, true_pp)
    refined, how = estimate_principal_points(model, set(model.cameras))
    pps = [from_colmap_pixels([c.principal_point_x, c.principal_point_y]) for c in refined.cameras.values()]
    assert np.allclose(pps, pps[0]) and np.linalg.norm(pps[0] - true_pp) < 2.0, pps[0]
    assert all("estimated by the final bundle adjustment" in h for h in how.values())
    assert all(abs(c.params[0] / 500 - 1) < 0.01 for c in refined.cameras.values())
    unlike = _mapped_model([400.0, 480, 560, 640, 720, 800, 880, 960], true_pp)
    same, how = estimate_principal_points(unlike, set(unlike.cameras))
    assert same is unlike and all("held at the start" in h and "focal lengths" in h for h in how.values())


def test_undetermined_focal_lengths_are_held_when_refining_them_loses_images(tmp_path, monkeypatch):
    """The mapper's first run (focal lengths refined) registers 3 of 5 images; the rerun with
    the undetermined camera held registers all 5: that one is kept and the report says so."""
    from threeview.sfm import run as sfm_run
    from threeview.sfm.calibration import CameraCalibration
    from threeview.sfm.viewgraph import ViewGraph

    class Model:
        def __init__(self, n):
            self.n = n

        def num_reg_images(self):
            return self.n

    def fake_incremental(db, image_dir, folder, *, held_cameras, **_):
        folder.mkdir(parents=True)
        (folder / "held").write_text(str(sorted(held_cameras)))
        return Model(5 if held_cameras else 3), True

    monkeypatch.setattr(sfm_run.colmap_io, "map_incremental", fake_incremental)
    edges = {(i, i + 1): None for i in range(4)}
    graph = ViewGraph([(100, 100)] * 5, [None] * 5, edges, {})
    cal = CameraCalibration(list(range(5)), 900.0, 0.4, False, prior=900.0, prior_source="undetermined estimate")
    from threeview.sfm.progress import StageTimer

    stage = StageTimer(verbose=False)
    from threeview.sfm.parts import mapping_parts

    (part,) = mapping_parts(graph, [f"{v}.png" for v in range(5)], [cal.images])
    model, held, seed, _, chain_report = sfm_run.map_images(stage, SfmOptions(verbose=False), tmp_path / "db", tmp_path,
                                                           tmp_path / "sparse", [], {}, [cal], graph, part=part)
    assert model.num_reg_images() == 5 and held == {1} and seed is None  # no reliable triplet: no seed
    assert chain_report is None  # every image registered: no chain needed
    assert (tmp_path / "sparse" / "held").read_text() == "[1]" and not (tmp_path / "sparse-held").exists()
    assert "held by the mapper" in cal.statement and "3 of 5" in cal.statement


def test_the_mapped_focal_length_says_what_it_rests_on():
    from threeview.sfm.calibration import CameraCalibration
    from threeview.sfm.run import mapped_focal_source

    determined = CameraCalibration([0], 900.0, 0.01, True, prior=900.0, prior_source="self-calibrated")
    undetermined = CameraCalibration([1], 700.0, 0.4, False, prior=700.0, prior_source="user prior")
    assert mapped_focal_source(determined, known=True, held=False) == "given, held"
    assert mapped_focal_source(determined, known=False, held=False).startswith("self-calibrated")
    assert "held at its start" in mapped_focal_source(undetermined, known=False, held=True)
    loose = mapped_focal_source(undetermined, known=False, held=False)
    assert loose.startswith("not determined by these images") and "user prior, 700.0 px" in loose


def test_global_mapper_registers_the_zoom_set(zoom, tmp_path):
    images, cameras = zoom
    result = sfm(ImageSet(list(images), [f"view{k}.png" for k in range(N_VIEWS)]), tmp_path,
                 SfmOptions(n_features=1500, max_size=None, per_image=3, mapper="global", verbose=False))
    assert all(result.registered())
    assert "mapping (pycolmap global)" in result.stage_seconds
    for mapped, cam in zip(result.mapped_focal_lengths(), cameras):
        assert abs(mapped / cam.focal_length - 1) < 0.03, (mapped, cam.focal_length)
    with pytest.raises(InvalidInputError, match="mapper"):
        sfm(ImageSet(list(images), [f"view{k}.png" for k in range(N_VIEWS)]), tmp_path / "bad", SfmOptions(mapper="glomap"))


def test_features_keep_byte_valued_descriptors_as_bytes():
    from threeview.features import Features
    from threeview.sfm.viewgraph import compact

    kp = np.zeros((3, 2))
    whole = np.array([[0, 17, 255], [3, 4, 5], [9, 8, 7]], np.float32)
    small = compact(Features(kp, whole))
    assert small.descriptors.dtype == np.uint8 and np.array_equal(small.descriptors, whole)
    for not_bytes in (whole + 0.5, whole * 2, whole - 1):  # fractions, 510, -1: kept as they are
        assert compact(Features(kp, not_bytes)).descriptors is not_bytes
    # Matching bytes gives the matches of the floats they came from.
    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, (40, 128)).astype(np.float32)
    b = np.clip(a[::-1] + rng.integers(-3, 4, a.shape), 0, 255).astype(np.float32)
    from threeview.features import match
    assert np.array_equal(match(compact(Features(np.zeros((40, 2)), a)), compact(Features(np.zeros((40, 2)), b))),
                          match(Features(np.zeros((40, 2)), a), Features(np.zeros((40, 2)), b)))


def test_feature_store_reads_each_images_features_from_its_file_and_keeps_a_window(tmp_path):
    from threeview.sfm.viewgraph import FeatureStore, save_features

    rng = np.random.default_rng(3)
    feats = [Features(rng.random((20 + k, 2)), rng.integers(0, 256, (20 + k, 128)).astype(np.uint8)) for k in range(6)]
    files = [tmp_path / f"{k}.npz" for k in range(6)]
    for f, x in zip(files, feats):
        save_features(f, x)
    store = FeatureStore(files, cached=2)
    for k in [0, 1, 2, 5, 0, -1]:
        assert np.array_equal(store[k].keypoints, feats[k].keypoints) and np.array_equal(store[k].descriptors, feats[k].descriptors)
        assert len(store._cache) <= 2
    assert [len(x.keypoints) for x in store[1:4]] == [21, 22, 23] and len(store) == 6
    with pytest.raises(IndexError):
        store[6]


def test_after_the_run_the_graph_reads_its_features_from_the_database(run):
    result, out = run
    assert not (out / ".features").exists()
    for i in range(N_VIEWS):
        img = cv2.imread(str(out / "images" / result.names[i]))
        fresh = detect(img, n_features=OPTIONS.n_features, max_size=OPTIONS.max_size, contrast_threshold=OPTIONS.contrast_threshold)
        stored = result.graph.features[i]
        assert np.allclose(stored.keypoints, fresh.keypoints, atol=1e-3) and np.array_equal(stored.descriptors, fresh.descriptors)


def test_cli_sfm_on_photos_with_exif_reports_the_exif_focal_lengths(zoom, tmp_path, capsys):
    """JPEGs carrying a 35 mm-equivalent focal length: the report, the table and the plot show
    it beside each camera's self-calibration, which a determined camera keeps."""
    from PIL import Image

    from threeview.cli import main
    from threeview.sfm.inputs import exif_focal_length

    images, cameras = zoom
    folder = tmp_path / "photos"
    folder.mkdir()
    for k, (img, cam) in enumerate(zip(images, cameras)):
        exif = Image.Exif()
        exif.get_ifd(0x8769)[0xA405] = round(cam.focal_length * 43.27 / np.hypot(*SIZE))
        Image.fromarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB)).save(folder / f"view{k}.jpg", exif=exif, quality=95)
    out = tmp_path / "out"
    assert main(["sfm", str(folder), "-o", str(out), "--features", "1500", "--max-size", "0", "--triplets-per-image", "3"]) == 0
    assert "f EXIF" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    for k, cam in enumerate(report["cameras"]):
        assert cam["image_prior"] == pytest.approx(exif_focal_length(folder / f"view{k}.jpg"))
        assert abs(cam["image_prior"] / cameras[k].focal_length - 1) < 0.05  # the 35 mm value is rounded to whole mm
        if cam["determined"]:
            assert "the EXIF focal length is" in cam["statement"]
        else:
            assert cam["prior_source"] == "EXIF focal length"


def test_one_mapper_thread_gives_the_same_model_every_time(run, tmp_path):
    from threeview.sfm import colmap as colmap_io

    _, out = run
    models = [colmap_io.map_incremental(out / "database.db", out / "images", tmp_path / f"m{k}", threads=1, verbose=False)[0]
              for k in range(2)]
    poses = [{im.name: (np.asarray(im.cam_from_world().matrix()), m.cameras[im.camera_id].params.copy())
              for im in m.images.values() if im.has_pose} for m in models]
    assert poses[0].keys() == poses[1].keys() and len(poses[0]) >= N_VIEWS
    for name, (pose, params) in poses[0].items():
        assert np.array_equal(pose, poses[1][name][0]) and np.array_equal(params, poses[1][name][1]), name
    with pytest.raises(InvalidInputError, match="mapper_threads"):
        sfm(ImageSet([], ["a.png"] * 3, tmp_path, sizes=[(64, 64)] * 3), tmp_path / "o", SfmOptions(mapper_threads=-1))


def test_a_databases_features_are_read_one_image_at_a_time_with_zeros_for_missing_descriptors(run, tmp_path):
    """``calibrate`` reads a database's features per image (``DatabaseFeatures``): the run's own
    features to COLMAP's float32 keypoints and byte descriptors; an image whose descriptors
    were deleted gets zero descriptors, one per keypoint."""
    import shutil
    import sqlite3

    from threeview.sfm.colmap import DatabaseFeatures, read_database

    result, out = run
    db = tmp_path / "database.db"
    shutil.copy(out / "database.db", db)
    graph, names, image_ids, *_ = read_database(db)
    assert isinstance(graph.features, DatabaseFeatures) and len(graph.features) == len(names)
    for v in range(N_VIEWS):
        ours, read = result.graph.features[v], graph.features[v]
        np.testing.assert_allclose(read.keypoints, ours.keypoints, atol=1e-3)  # float32 in the database
        assert read.descriptors.dtype == np.uint8 and read.descriptors.shape == (len(ours.keypoints), 128)
    with sqlite3.connect(db) as con:
        con.execute("DELETE FROM descriptors WHERE image_id = ?", (image_ids[1],))
    missing = DatabaseFeatures(db, image_ids)[1]
    assert missing.descriptors.shape == (len(missing.keypoints), 128) and not missing.descriptors.any()
