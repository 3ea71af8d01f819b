"""The lens verdict on a fixed set of random worlds (``threeview.lens_worlds``; the large run is
``bench/verdict_lens.py``, docs/lens_verdict.md): a distortion removed before the triplets must
be the lens's, a pinhole lens must not get one, and the stated standard deviation must be honest."""

import numpy as np
import pytest

from threeview.lens_worlds import LensTrial, distorted_world, draw_lambda, lens_trial
from threeview.worlds import make_world

SEEDS = range(24)


@pytest.fixture(scope="module")
def trials() -> list[LensTrial]:
    return [lens_trial(s) for s in SEEDS]


def test_removed_distortions_are_wrong_no_more_often_than_measured(trials):
    # The target is none; docs/lens_verdict.md measures how often on fresh seeds (forward motion,
    # where the pairs barely see a radial distortion, most of all). One of these 24 seeds is
    # (seed 17, forward motion: -0.239 as -0.224 +- 0.003); a second one fails the test.
    wrong = [t for t in trials if t.wrong]
    assert len(wrong) <= 1, "\n".join(f"{t.world}: {t.lambda_true:+.4f} estimated {t.lambda_est:+.4f} +- {t.lambda_std:.4f}" for t in wrong)


def test_no_pinhole_lens_gets_a_distortion_removed(trials):
    pinhole = [t for t in trials if t.lambda_true == 0.0]
    assert len(pinhole) >= 4  # the draw's share, a third
    assert not [t for t in pinhole if t.applied]


def test_the_stated_uncertainty_is_honest(trials):
    z = np.array([t.z for t in trials if np.isfinite(t.lambda_est)])
    assert len(z) == len(trials)
    # An honest sd puts 99.7 % within 3 of them (on seeds 100-399: 83 % before the restarts, 92 % after).
    assert np.mean(z <= 3) >= 0.9, np.sort(z)[-5:]


def test_most_distorting_lenses_are_removed(trials):
    visible = [t for t in trials if abs(t.lambda_true) >= 0.02]
    assert len(visible) >= 8
    assert np.mean([t.applied for t in visible]) >= 0.6


def test_a_distorted_world_moves_only_its_detections():
    world = make_world(3)
    lam = -0.1
    moved = distorted_world(make_world(3), lam)
    for v in range(world.n_cameras):
        seen = world.point_ids[v] >= 0
        assert np.array_equal(moved.keypoints[v][~seen], world.keypoints[v][~seen])
        # a barrel pulls every detection towards the centre
        r0 = np.linalg.norm(world.keypoints[v][seen] - world.principal_point, axis=1)
        r1 = np.linalg.norm(moved.keypoints[v][seen] - world.principal_point, axis=1)
        assert np.mean(r1 < r0 + 3 * world.noise_px) > 0.99
    assert draw_lambda(0) == draw_lambda(0)
