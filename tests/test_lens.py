"""Lenses: the camera-model names, the division model's estimate from pairs (the core's
``distortion``), its conversion to COLMAP's radial term, and the verdict it gives a focal length."""

import numpy as np
import pytest

from threeview.errors import InvalidInputError
from threeview.lens import (CAMERA_MODELS, DivisionEstimate, LensCalibration, check_camera_model, colmap_params, confirms, estimate_lens,
                            judge_lens)
from threeview.sfm.lenses import lens_groups
from threeview.sfm.options import SfmOptions

SIZE = (1024, 768)
CENTRE = (511.5, 383.5)


def lens(lam: float) -> DivisionEstimate:
    return DivisionEstimate(lam, 0.0, 1.0, list(CENTRE), 0.5 * float(np.hypot(*SIZE)), 0.0, 0.0, 0, 0, 0)


def pairs_through(model: DivisionEstimate, seed: int, sigma: float = 0.3):
    """Three pairs of a random 3-D cloud seen by cameras of focal length 800 through ``model``."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([-3.5, -2.6, 4.0], [3.5, 2.6, 6.0], (800, 3))  # filling the frame: the corners see the lens
    f = 800.0
    out = []
    for (ta, tb) in [((0, 0, 0), (0.8, 0.1, 0)), ((0, 0, 0), (-0.5, 0.6, 0.3)), ((0.8, 0.1, 0), (-0.5, 0.6, 0.3))]:
        views = []
        for t in (ta, tb):
            a = np.radians(8 * t[0])
            R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
            x = (X - t) @ R.T
            views.append(model.distort(f * x[:, :2] / x[:, 2:] + CENTRE) + rng.normal(0, sigma, (len(X), 2)))
        keep = np.all([np.isfinite(v).all(1) & (v >= 0).all(1) & (v < SIZE).all(1) for v in views], axis=0)
        out.append((views[0][keep], views[1][keep]))
    return out


def test_the_division_model_round_trips():
    m = lens(-0.12)
    p = np.array([[0.0, 0.0], [1023.0, 767.0], [300.0, 600.0]])
    np.testing.assert_allclose(m.undistort(m.distort(p)), p, atol=1e-9)
    assert m.corner_shift_px > 0  # a barrel's corners move outwards when undistorted


@pytest.mark.parametrize("lam", [-0.1, -0.03, 0.04])
def test_a_lens_is_estimated_from_its_pairs(lam):
    est = estimate_lens(pairs_through(lens(lam), seed=int(100 * abs(lam))), SIZE, CENTRE)
    assert abs(est.lambda_ - lam) < max(4 * est.lambda_std, 1e-3), est
    assert est.determined and est.visible, est
    assert est.rms_px < est.rms_px_pinhole


def test_a_pinhole_lens_is_not_visible():
    est = estimate_lens(pairs_through(lens(0.0), seed=7), SIZE, CENTRE)
    assert est.determined and not est.visible, est


def test_the_radial_term_matches_colmaps_to_first_order():
    pycolmap = pytest.importorskip("pycolmap")
    f, k1 = 800.0, -0.02
    cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=SIZE[0], height=SIZE[1], params=[f, CENTRE[0] + 0.5, CENTRE[1] + 0.5, k1])
    scale = 0.5 * float(np.hypot(*SIZE))
    m = lens(k1 * scale**2 / f**2)
    assert m.colmap_k1(f) == pytest.approx(k1)
    corner_u = np.array([[0.0, 0.0]]) - CENTRE
    distorted = np.asarray(cam.img_from_cam(np.c_[corner_u / f, [1.0]])) - 0.5  # COLMAP pixel centres are at 0.5
    # Second-order terms (k1^2 r^4 ~ 1e-3 of the radius here) are left to bundle adjustment.
    assert np.linalg.norm(m.undistort(distorted) - [0.0, 0.0]) < 1e-3 * np.linalg.norm(corner_u)


def test_a_pinhole_model_on_a_distorting_lens_is_biased_and_a_radial_model_removes_it():
    est = estimate_lens(pairs_through(lens(-0.08), seed=3), SIZE, CENTRE)
    pinhole = judge_lens([0, 1], est, None, "SIMPLE_PINHOLE")
    assert not pinhole.applied and "biased" in pinhole.doubt
    radial = judge_lens([0, 1], est, None, "SIMPLE_RADIAL")
    assert radial.applied and radial.doubt is None
    undetermined = judge_lens([0, 1], est._replace(lambda_std=0.02), None, "SIMPLE_RADIAL")
    assert "uncertain" in undetermined.doubt
    assert isinstance(judge_lens([0], None, "no pair", "SIMPLE_RADIAL"), LensCalibration)


def test_a_distortion_the_pairs_alone_do_not_show_is_neither_removed_nor_called_biased():
    joint = lens(-0.03)
    assert confirms(joint, [-0.031, -0.025, -0.04]) is None
    assert confirms(lens(-0.005), [0.2, -0.2, np.nan]) is None  # not visible: nothing to confirm
    for alone in ([-0.03, +0.02, -0.03], [-0.03, -0.004, -0.03], [-0.03, np.nan, -0.03]):
        why = confirms(joint, alone)
        assert why is not None and why.startswith("each pair alone"), alone
        pinhole = judge_lens([0, 1, 2], joint, None, "SIMPLE_PINHOLE", why)
        assert pinhole.doubt is None and why in pinhole.statement
        radial = judge_lens([0, 1, 2], joint, None, "SIMPLE_RADIAL", why)
        assert not radial.applied and radial.k1(900.0) == 0.0 and "do not agree" in radial.doubt
    assert judge_lens([0, 1, 2], joint, None, "SIMPLE_RADIAL").k1(900.0) == pytest.approx(joint.colmap_k1(900.0))


def test_camera_models_are_checked_and_parametrised():
    with pytest.raises(InvalidInputError, match="camera_model"):
        check_camera_model("FISHEYE_OF_MY_OWN")
    with pytest.raises(InvalidInputError, match="camera_model"):
        SfmOptions(camera_model="simple_radial")
    for name, params in CAMERA_MODELS.items():
        assert len(colmap_params(name, 900.0, (512.0, 384.0), -0.05)) == len(params)
    assert colmap_params("SIMPLE_RADIAL", 900.0, (512.0, 384.0), -0.05)[3] == -0.05
    assert colmap_params("OPENCV_FISHEYE", 900.0, (512.0, 384.0), -0.05)[4:] == [0.0] * 4


def test_lens_groups_split_sizes_and_exif_focal_lengths():
    sizes = [(100, 80)] * 3 + [(80, 100)]
    assert lens_groups(sizes) == [[0, 1, 2], [3]]
    assert lens_groups(sizes, [50.0, 50.0, 70.0, None]) == [[0, 1], [2], [3]]


def test_distortion_terms_are_the_params_beyond_the_pinhole():
    from threeview.lens import distortion_terms

    assert distortion_terms("SIMPLE_PINHOLE", [500.0, 320.0, 240.0]) == {}
    assert distortion_terms("SIMPLE_RADIAL", [500.0, 320.0, 240.0, -0.05]) == {"k": -0.05}
    assert distortion_terms("OPENCV", [500, 501, 320, 240, 0.1, 0.2, 0.3, 0.4]) == {"k1": 0.1, "k2": 0.2, "p1": 0.3, "p2": 0.4}
    with pytest.raises(InvalidInputError, match="camera_model"):
        distortion_terms("FISHEYE9", [1.0])


def test_pairs_that_show_different_distortions_leave_each_camera_its_own_radial_term():
    """A zoom lens without EXIF: one lambda per image in pixels, so the pairs disagree."""
    from threeview.lens import DISAGREEING_PAIRS, mapped_model

    # Two pairs through a strong barrel, one through a mild one: the joint lambda is neither.
    pairs = pairs_through(lens(-0.12), seed=3)[:2] + pairs_through(lens(-0.01), seed=4)[2:]
    est = estimate_lens(pairs, SIZE, CENTRE)
    assert est.pair_dispersion > DISAGREEING_PAIRS and est.disagrees, est
    radial = judge_lens(range(3), est, None, "SIMPLE_RADIAL")
    assert not radial.applied and radial.doubt.startswith("uncertain: the pairs show distortions that differ")
    assert mapped_model("SIMPLE_RADIAL", radial) == "SIMPLE_RADIAL"
    # Agreeing pairs of an undistorted lens keep the pinhole counterpart.
    agreeing = judge_lens(range(3), estimate_lens(pairs_through(lens(0.0), seed=7), SIZE, CENTRE), None, "SIMPLE_RADIAL")
    assert not agreeing.estimate.disagrees and mapped_model("SIMPLE_RADIAL", agreeing) == "SIMPLE_PINHOLE"
