"""The two-view baseline, checked against poselib (the peer) and the truth."""

import numpy as np
import pytest

import threeview
from helpers import scenes
from threeview.synthetic import rotation_angle_deg

poselib = pytest.importorskip("poselib")


def test_two_view_focal_lengths_agree_with_poselib():
    # Measured: agreement to 3.7e-9 relative at worst; threeview is within 1e-12 of the truth
    # there, so the residual disagreement is poselib's rounding.
    compared = 0
    for scene, rng in scenes(11, 200):
        F = scene.fundamental(0, 1) * rng.uniform(0.1, 10)
        pp = scene.cameras[0].K[:2, 2]
        try:
            f0, f1 = threeview.two_view_focal_lengths(F, image_size=scene.image_size)
        except threeview.ThreeViewError:
            continue
        c0, c1 = poselib.focals_from_fundamental(F, pp, pp)
        assert np.isclose(f0, c0.focal(), rtol=1e-8, atol=0), (f0, c0.focal())
        assert np.isclose(f1, c1.focal(), rtol=1e-8, atol=0), (f1, c1.focal())
        assert np.isclose(f0, scene.cameras[0].focal_length, rtol=1e-10, atol=0)
        assert np.isclose(f1, scene.cameras[1].focal_length, rtol=1e-10, atol=0)
        compared += 1
    assert compared >= 190


def test_two_view_recovers_the_relative_pose():
    for scene, rng in scenes(12, 100):
        a, b = scene.matches(1, 2)
        tv = threeview.two_view(scene.fundamental(1, 2), a, b, image_size=scene.image_size, cameras=(1, 2))
        c1, c2 = scene.cameras[1], scene.cameras[2]
        R = c2.R @ c1.R.T
        t = c2.t - R @ c1.t
        assert rotation_angle_deg(tv.R, R) < 1e-6
        assert np.allclose(tv.t, t / np.linalg.norm(t), atol=1e-8)
        assert tv.in_front == 1.0 and tv.sign_margin == pytest.approx(1.0)


def test_imaginary_focal_length_names_the_camera_of_the_pair():
    rng = np.random.default_rng(13)
    seen = set()
    for _ in range(500):
        U, _, Vt = np.linalg.svd(rng.normal(size=(3, 3)))
        F = U @ np.diag([1.0, rng.uniform(0.1, 1), 0.0]) @ Vt
        try:
            threeview.two_view_focal_lengths(F, image_size=(1000, 800))
        except threeview.ImaginaryFocalLengthError as exc:
            seen.add(exc.camera)
        except threeview.DegenerateConfigurationError:
            pass
    assert seen == {0, 1}
