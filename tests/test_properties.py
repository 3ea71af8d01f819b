"""Property-based checks (hypothesis): whatever arrays a caller passes, the API returns finite
results or raises a threeview error; it never crashes, hangs or returns NaN as a success."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import threeview

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
finite = st.floats(-1e6, 1e6, allow_nan=False, width=64)
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def finite_result(res: threeview.ThreeViewResult) -> bool:
    return all(np.isfinite(c.focal_length) and c.focal_length > 0 and np.all(np.isfinite(c.R)) and np.all(np.isfinite(c.t))
               for c in res.cameras)


@SETTINGS
@given(
    F=st.lists(arrays(np.float64, (3, 3), elements=floats), min_size=3, max_size=3),
    n=st.integers(0, 12),
    pts=arrays(np.float64, (6, 12, 2), elements=floats),
)
def test_decompose_on_arbitrary_input(F, n, pts):
    m = [(pts[2 * k, :n], pts[2 * k + 1, :n]) for k in range(3)]
    try:
        res = threeview.decompose(*F, *m, image_size=(640, 480))
    except threeview.ThreeViewError:
        return
    assert finite_result(res)


@SETTINGS
@given(F=st.lists(arrays(np.float64, (3, 3), elements=finite), min_size=3, max_size=3), pts=arrays(np.float64, (6, 20, 2), elements=finite))
def test_decompose_on_finite_random_geometry(F, pts):
    m = [(pts[2 * k], pts[2 * k + 1]) for k in range(3)]
    try:
        res = threeview.decompose(*F, *m, image_size=(640, 480))
    except threeview.ThreeViewError:
        return
    assert finite_result(res)


@SETTINGS
@given(pts=arrays(np.float64, (2, 30, 2), elements=finite), threshold=st.floats(0.01, 50))
def test_find_fundamental_on_random_points(pts, threshold):
    try:
        F, mask, info = threeview.find_fundamental(pts[0], pts[1], threshold, 0.99, 200)
    except threeview.ThreeViewError:
        return
    assert np.all(np.isfinite(F)) and mask.shape == (30,) and info.num_inliers == mask.sum()


@SETTINGS
@given(obs=arrays(np.float64, (10, 3, 2), elements=st.one_of(finite, st.just(np.nan))))
def test_triangulate_on_random_observations(obs):
    rng = np.random.default_rng(0)
    from threeview.synthetic import random_scene

    scene = random_scene(rng)
    res = threeview.decompose(*[scene.fundamental(i, j) for i, j in ((0, 1), (0, 2), (1, 2))],
                              *[scene.matches(i, j) for i, j in ((0, 1), (0, 2), (1, 2))], image_size=scene.image_size)
    try:
        pc = threeview.triangulate(res, obs)
    except threeview.ThreeViewError:
        return
    ok = pc.converged
    assert np.all(np.isfinite(pc.xyz[ok])) and np.all(np.isfinite(pc.error_px[ok]))
