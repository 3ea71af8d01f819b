"""Bundle adjustment (pycolmap) of the three-view initialisation, and the exported models."""

import numpy as np
import pytest

import threeview
from threeview.export import read_ply, write_colmap, write_ply
from threeview import refine
from threeview.refine import RefineOptions, bundle_adjust, reprojection_errors, to_pycolmap
from threeview.synthetic import random_scene
from threeview.views import PAIRS

from helpers import errors

pycolmap = pytest.importorskip("pycolmap")


def noisy_initialisation(rng, sigma, n=200, **kw):
    scene = random_scene(rng, n_points=n, **kw)
    kps = [scene.project(i) + rng.normal(scale=sigma, size=(n, 2)) for i in range(3)]
    ids = np.arange(n)
    # Half the points in all three views, the rest in one pair each.
    links = [np.c_[ids, ids][(ids % 2 == 0) | (ids % 6 == 2 * k + 1)] for k in range(3)]
    Fs = [threeview.fundamental_8point(kps[i][links[k][:, 0]], kps[j][links[k][:, 1]]) for k, (i, j) in enumerate(PAIRS)]
    res = threeview.decompose(*Fs, *[(kps[i][l[:, 0]], kps[j][l[:, 1]]) for l, (i, j) in zip(links, PAIRS)], image_size=scene.image_size)
    cloud = threeview.reconstruct_points(res, kps, links)
    return scene, kps, res, cloud


class _Cams:
    def __init__(self, cameras):
        self.cameras = cameras


def test_bundle_adjustment_reaches_the_noise_level_and_moves_towards_the_truth():
    rng = np.random.default_rng(5)
    sigma = 1.0
    before, after, rms = [], [], []
    for _ in range(8):
        scene, kps, res, cloud = noisy_initialisation(rng, sigma)
        ref = bundle_adjust(cloud, kps, [scene.image_size] * 3, RefineOptions(loss="trivial", outlier_px=None))
        assert ref.termination == "CONVERGENCE"
        assert ref.final_rms_px < ref.initial_rms_px
        before.append(errors(res, scene))
        after.append(errors(_Cams(ref.cameras), scene))
        rms.append(ref.final_rms_px)
        # The result is in threeview's gauge: camera 0 the world frame, |C1| = 1.
        assert np.allclose(ref.cameras[0].R, np.eye(3), atol=1e-9) and np.allclose(ref.cameras[0].t, 0, atol=1e-9)
        assert abs(np.linalg.norm(ref.cameras[1].centre) - 1) < 1e-9
        # Its own error measure agrees with the refined model's.
        assert np.isfinite(ref.xyz[ref.kept]).all() and np.isnan(ref.xyz[~ref.kept]).all()
    before, after = np.array(before), np.array(after)
    # Per observation, the 2-D error of Gaussian pixel noise has RMS sqrt(2) sigma minus what
    # the fit absorbs: between sigma and sqrt(2) sigma.
    assert 0.8 * sigma < np.median(rms) < 1.45 * sigma, rms
    for k, what in enumerate(("focal", "rotation", "centre")):
        assert np.median(after[:, k]) < np.median(before[:, k]), (what, before[:, k], after[:, k])


def test_outliers_are_deleted_after_the_first_pass():
    rng = np.random.default_rng(2)
    scene, kps, res, cloud = noisy_initialisation(rng, 0.5)
    kps = [k.copy() for k in kps]
    bad = rng.choice(len(kps[1]), 15, replace=False)
    kps[1][bad] += rng.normal(scale=30, size=(15, 2))
    ref = bundle_adjust(cloud, kps, [scene.image_size] * 3, RefineOptions(outlier_px=3.0))
    assert ref.outliers_removed >= 10
    assert ref.final_rms_px < 1.0
    ids = cloud.keypoint_ids
    clean = [(n, 1, ids[n, 1]) for n in range(len(ids)) if ref.kept[n] and ids[n, 1] >= 0 and ids[n, 1] not in set(bad)]
    assert np.median(reprojection_errors(ref.reconstruction, ref.xyz, kps, clean)) < 1.0


def test_shared_camera_and_principal_point_guard():
    rng = np.random.default_rng(3)
    scene, kps, res, cloud = noisy_initialisation(rng, 0.5, focal_lengths=[900.0] * 3)
    ref = bundle_adjust(cloud, kps, [scene.image_size] * 3, RefineOptions(shared_camera=True))
    f = ref.focal_lengths
    assert np.ptp(f) == 0 and abs(f[0] / 900 - 1) < 0.05
    assert ref.reconstruction.num_cameras() == 1
    # A shift limit of zero makes any principal-point motion "unobservable": held and said.
    ref = bundle_adjust(cloud, kps, [scene.image_size] * 3, RefineOptions(refine_principal_point=True, principal_point_max_shift=0.0))
    assert any("principal points" in w for w in ref.warnings)
    assert all(np.allclose(c.principal_point, d.principal_point) for c, d in zip(ref.cameras, cloud.cameras))


def test_bad_options_and_input_are_typed_errors():
    rng = np.random.default_rng(4)
    scene, kps, res, cloud = noisy_initialisation(rng, 0.5)
    sizes = [scene.image_size] * 3
    for bad, arg in (({"loss": "l2"}, "loss"), ({"loss_scale_px": -1}, "loss_scale_px"), ({"max_iterations": 0}, "max_iterations"),
                     ({"outlier_px": float("nan")}, "outlier_px")):
        with pytest.raises(threeview.InvalidInputError) as e:  # when made: no adjustment can get them
            RefineOptions(**bad)
        assert e.value.argument == arg
    with pytest.raises(threeview.InvalidInputError, match="shared_camera"):
        bundle_adjust(cloud, kps, [(100, 100), (100, 100), (200, 100)], RefineOptions(shared_camera=True))
    few = threeview.reconstruct_points(res, kps, [np.c_[np.arange(5), np.arange(5)]] * 3)
    with pytest.raises(threeview.InvalidInputError, match="at least 10"):
        bundle_adjust(few, kps, sizes)


def test_colmap_model_and_ply_round_trip(tmp_path):
    rng = np.random.default_rng(6)
    scene, kps, res, cloud = noisy_initialisation(rng, 0.5)
    ref = bundle_adjust(cloud, kps, [scene.image_size] * 3)
    for text in (False, True):
        folder = write_colmap(ref.reconstruction, tmp_path / ("text" if text else "bin"), text=text)
        model = pycolmap.Reconstruction(str(folder))
        assert model.num_reg_images() == 3 and model.num_points3D() == int(ref.kept.sum())
        got = sorted(model.images[k].cam_from_world().matrix()[:, 3].tolist() for k in model.images)
        want = sorted(c.t.tolist() for c in ref.cameras)
        assert np.allclose(got, want, atol=1e-6)
    assert not list(tmp_path.glob(".*partial*"))
    initial, ids = to_pycolmap(cloud, kps, [scene.image_size] * 3)
    assert initial.num_points3D() == int(cloud.converged.sum()) == len(ids)
    xyz, rgb = read_ply(write_ply(tmp_path / "p.ply", ref.xyz))
    assert np.allclose(xyz, ref.xyz[ref.kept], atol=1e-5) and rgb.shape == (len(xyz), 3)


def test_the_colmap_model_uses_colmaps_pixel_centres_and_fills_point_errors():
    """COLMAP puts the centre of the top-left pixel at (0.5, 0.5): a point projects to
    threeview's pixel + 0.5 in the exported model, and each point's error is its track's mean
    reprojection error (not -1)."""
    rng = np.random.default_rng(4)
    scene, kps, res, cloud = noisy_initialisation(rng, 0.5)
    model, point_ids = to_pycolmap(cloud, kps, [scene.image_size] * 3)
    errs = []
    for pid, n in point_ids.items():
        point = model.point3D(pid)
        per_obs = []
        for el in point.track.elements:
            image = model.image(el.image_id)
            proj = model.camera(image.camera_id).img_from_cam(image.cam_from_world() * point.xyz)
            c = cloud.cameras[el.image_id - 1]
            X = c.R @ cloud.xyz[n] + c.t
            assert np.allclose(proj, X[:2] / X[2] * c.focal_length + c.principal_point + 0.5, atol=1e-6)
            assert np.allclose(image.points2D[el.point2D_idx].xy, kps[el.image_id - 1][el.point2D_idx] + 0.5)
            per_obs.append(np.linalg.norm(proj - image.points2D[el.point2D_idx].xy))
        assert point.error == pytest.approx(np.mean(per_obs), rel=1e-6)
        errs.append(point.error)
    # pycolmap's summary (mean over points of their errors) is no longer 0.
    assert min(errs) >= 0 and np.mean(errs) > 0.1
    assert model.compute_mean_reprojection_error() == pytest.approx(np.mean(errs), rel=1e-9)
    # Bundle adjustment goes through the model and back: held principal points come back unshifted.
    ref = bundle_adjust(cloud, kps, [scene.image_size] * 3)
    for c, c0 in zip(ref.cameras, cloud.cameras):
        assert np.allclose(c.principal_point, c0.principal_point, atol=1e-9)


def test_a_diverged_adjustment_keeps_the_initial_cameras(monkeypatch):
    """Ceres ending far from where it started (the issue's RMS 4.9 -> 152 px on endoscopy) is
    injected by spoiling the solved model: the initial cameras come back, with a warning that
    gives both RMS values."""
    from threeview import refine

    rng = np.random.default_rng(6)
    scene, kps, res, cloud = noisy_initialisation(rng, 0.5)
    real = refine.adjust_once

    def spoiled(rec, options, refine_pp):
        summary = real(rec, options, refine_pp)
        for cam in rec.cameras.values():
            cam.params = [cam.params[0] * 3, *cam.params[1:]]
        return summary

    monkeypatch.setattr(refine, "adjust_once", spoiled)
    ref = bundle_adjust(cloud, kps, [scene.image_size] * 3, RefineOptions(outlier_px=None))
    assert ref.kept_initial and "diverged" in ref.warnings[-1] and "initial cameras are kept" in ref.warnings[-1]
    rms = [float(x) for x in __import__("re").findall(r"RMS ([\d.]+) px initial, ([\d.e+]+) px refined", ref.warnings[-1])[0]]
    assert rms[0] == pytest.approx(ref.initial_rms_px, rel=1e-2) and rms[1] > 3 * rms[0]
    for c, c0 in zip(ref.cameras, cloud.cameras):
        assert c.focal_length == c0.focal_length and np.array_equal(c.R, c0.R)
    assert ref.final_rms_px == ref.initial_rms_px and ref.reconstruction.num_points3D() == int(cloud.converged.sum())
    # A focal length no camera can have is divergence too, whatever the residuals say.
    monkeypatch.setattr(refine, "adjust_once", lambda rec, o, p: [setattr(c, "params", [1e-9, *c.params[1:]]) for c in rec.cameras.values()]
                        and real(rec, RefineOptions(refine_focal_length=False, outlier_px=None), p))
    ref = bundle_adjust(cloud, kps, [scene.image_size] * 3, RefineOptions(outlier_px=None))
    assert ref.kept_initial and "focal length went to 1e-09 px" in ref.warnings[-1]
    monkeypatch.setattr(refine, "adjust_once", real)
    assert not bundle_adjust(cloud, kps, [scene.image_size] * 3).kept_initial


def test_focal_std_of_generic_scenes_is_their_error_scale():
    """The covariance's focal standard deviation is the size of the actual focal errors of
    generic scenes (not a bound far off in either direction), and then they stay free."""
    rng = np.random.default_rng(5)
    ratios = []
    for _ in range(8):
        scene, kps, res, cloud = noisy_initialisation(rng, 1.0)
        ref = bundle_adjust(cloud, kps, [scene.image_size] * 3)
        std = np.array(ref.focal_std)
        assert np.isfinite(std).all() and std.max() < refine.HOLD_FOCAL_STD, std
        assert not any("held at the initial ones" in w for w in ref.warnings), ref.warnings
        truth = np.array([c.focal_length for c in scene.cameras])
        ratios += list(np.abs(ref.focal_lengths / truth - 1) / std)
    # |error| / std of a Gaussian has median 0.67.
    assert 0.2 < np.median(ratios) < 2.0, ratios


def forward_motion(lateral: float, rng):
    """Three cameras moving along their optical axis (by 0.3, `lateral` sideways) with no
    rotation: the focal lengths are not determined. Initial cameras: the true poses with the
    focal lengths 20 % off, points triangulated from them."""
    from threeview.cameras import Camera

    size, f, n = (1024, 768), 800.0, 300
    pp = np.array([(size[0] - 1) / 2, (size[1] - 1) / 2])
    X = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(3, 6, n)]
    cams = [Camera(f, pp, np.eye(3), -np.array([lateral * k * (-1) ** k, 0.0, 0.3 * k])) for k in range(3)]
    kps = [(X @ c.R.T + c.t)[:, :2] / (X @ c.R.T + c.t)[:, 2:] * f + pp + rng.normal(scale=0.5, size=(n, 2)) for c in cams]
    ids = np.c_[np.arange(n), np.arange(n)]
    return threeview.reconstruct_points([c._replace(focal_length=1.2 * f) for c in cams], kps, [ids] * 3), kps, size


def test_undetermined_focal_lengths_are_held_and_said():
    cloud, kps, size = forward_motion(0.02, np.random.default_rng(1))
    ref = bundle_adjust(cloud, kps, [size] * 3)
    # Nearly pure forward motion: a singular covariance (or a one-sigma interval reaching f = 0).
    assert not max(ref.focal_std) < refine.HOLD_FOCAL_STD, ref.focal_std
    assert np.allclose(ref.focal_lengths, 960.0), ref.focal_lengths
    assert ref.termination == "CONVERGENCE"
    assert any("not determined by these views" in w and "held at the initial ones" in w for w in ref.warnings), ref.warnings
    # Without the hold they go where the flat cost lets them: far from where they started.
    free = bundle_adjust(cloud, kps, [size] * 3, RefineOptions(hold_undetermined_focal=False))
    assert np.abs(free.focal_lengths / 960.0 - 1).max() > 0.05, free.focal_lengths


def test_barely_determined_focal_lengths_stay_free_with_a_warning():
    cloud, kps, size = forward_motion(0.3, np.random.default_rng(1))
    ref = bundle_adjust(cloud, kps, [size] * 3)
    assert refine.FOCAL_STD < max(ref.focal_std) < refine.HOLD_FOCAL_STD, ref.focal_std
    assert not np.allclose(ref.focal_lengths, 960.0)
    assert any("barely determine them" in w for w in ref.warnings), ref.warnings
