"""The incremental mapping's seed pair: the triplets' median triangulation angles and the pair
COLMAP's initial-pair checks would pass."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pycolmap")


def _camera_at(centre, R=np.eye(3)):
    from threeview.cameras import Camera

    return Camera(500.0, np.array([320.0, 240.0]), R, -R @ np.asarray(centre, float))


def test_the_triplets_median_triangulation_angles():
    from types import SimpleNamespace

    from threeview.sfm.triplets import median_triangulation_angles

    # Points on the axis 10 units ahead of cameras 0 and 1, 2 x tan(10 deg) x 10 apart: 20 deg;
    # camera 2 sees only the first point, with camera 0.
    d = 10 * np.tan(np.radians(10))
    xyz = np.array([[0.0, 0.0, 10.0], [0.0, 0.1, 10.0], [0.0, -0.1, 10.0]])
    views = np.array([[True, True, True], [True, True, False], [True, True, False]])
    cloud = SimpleNamespace(xyz=xyz, views=views, cameras=(_camera_at([-d, 0, 0]), _camera_at([d, 0, 0]), _camera_at([-d, 0, 0])))
    a01, a02, a12 = median_triangulation_angles(cloud)
    assert a01 == pytest.approx(2 * np.degrees(np.arctan(d / np.hypot(10, 0.1))), rel=1e-9)
    assert a02 == pytest.approx(0.0, abs=1e-5)  # one centre
    assert a12 == pytest.approx(20.0, rel=1e-9)
    cloud.views = np.zeros((3, 3), bool)
    assert median_triangulation_angles(cloud) == (0.0, 0.0, 0.0)


def test_the_seed_pair_is_one_colmaps_initial_pair_checks_would_pass():
    """The strongest reliable triplet's pairs that move along the camera axes (COLMAP's forward
    motion) or see their points under a small angle are passed over; an unreliable triplet is
    never a seed; None when no pair would pass."""
    from threeview.sfm.run import seed_pair
    from threeview.sfm.triplets import TripletEstimate

    forward = TripletEstimate((0, 1, 2), 900, cameras=(_camera_at([0, 0, 0]), _camera_at([0, 0, 1]), _camera_at([0, 0, 2])),
                              reliable=True, pair_angle_deg=(30.0, 30.0, 30.0))
    narrow = TripletEstimate((3, 4, 5), 800, cameras=(_camera_at([0, 0, 0]), _camera_at([1, 0, 0]), _camera_at([2, 0, 0])),
                             reliable=True, pair_angle_deg=(3.0, 3.9, 3.0))
    sideways = TripletEstimate((6, 7, 8), 700, cameras=(_camera_at([0, 0, 0]), _camera_at([1, 0, 0]), _camera_at([3, 0, 0])),
                               reliable=True, pair_angle_deg=(5.0, 12.0, 8.0))
    unreliable = TripletEstimate((9, 10, 11), 1000, cameras=sideways.cameras, reliable=False, pair_angle_deg=(20.0, 20.0, 20.0))
    assert seed_pair([unreliable, forward, narrow, sideways]) == (6, 8)  # the farthest apart of the triplet
    assert seed_pair([unreliable, forward, narrow]) is None
