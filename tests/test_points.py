"""Secs. 8-9 through the Python API: correction, triangulation, tracks, against OpenCV and
a general-purpose constrained optimiser."""

import numpy as np
import pytest

import threeview
from helpers import observe, scenes, solve

cv2 = pytest.importorskip("cv2")
optimize = pytest.importorskip("scipy.optimize")


def setup(seed, **kw):
    (scene, rng), = list(scenes(seed, 1, n_points=120, **kw))
    Fs, m = observe(scene, rng)
    return scene, solve(scene, Fs, m), rng


def truth_points(scene):
    c0, c1 = scene.cameras[0], scene.cameras[1]
    d = np.linalg.norm(c1.centre - c0.centre)
    return (c0.R @ (scene.points - c0.centre).T).T / d


def F_cv(ci, cj):
    """x_j^T F x_i = 0 for two threeview cameras."""
    R = cj.R @ ci.R.T
    t = cj.t - R @ ci.t
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(cj.K).T @ tx @ R @ np.linalg.inv(ci.K)


def all_matches(scene, sigma, rng):
    """Keypoints per image (every point seen everywhere) and index matches where a quarter of
    the points is three-view and the rest pair-only."""
    n = len(scene.points)
    kps = [scene.project(i) + rng.normal(scale=sigma, size=(n, 2)) if sigma else scene.project(i) for i in range(3)]
    ids = np.arange(n)
    group = ids % 4  # 0: three-view, 1: pair 01, 2: pair 02, 3: pair 12
    m01 = np.c_[ids, ids][(group == 0) | (group == 1)]
    m02 = np.c_[ids, ids][(group == 0) | (group == 2)]
    m12 = np.c_[ids, ids][(group == 3)]
    return kps, [m01, m02, m12], group


def test_exact_data_is_reconstructed_exactly():
    for seed in range(10):
        scene, res, rng = setup(seed)
        kps, ms, group = all_matches(scene, 0.0, rng)
        pc = threeview.reconstruct_points(res, kps, ms)
        assert len(pc) == len(scene.points) and not pc.mirrored
        order = np.argsort(np.max(pc.keypoint_ids, axis=1))
        X = truth_points(scene)
        assert np.allclose(pc.xyz[order], X, atol=1e-9 * np.abs(X).max())
        assert np.all(pc.error_px < 1e-9)
        for v in range(3):
            seen = pc.views[:, v]
            assert np.allclose(pc.corrected[seen, v], kps[v][pc.keypoint_ids[seen, v]], atol=1e-9)
        assert np.sum(pc.source == threeview.THREE_VIEW) == np.sum(group == 0)


def test_two_view_correction_agrees_with_opencv_correct_matches():
    # Measured (1,800 matches, 1 px noise): median difference 1e-5 px, max 4e-3 px, and where
    # they differ threeview's correction has the lower squared distance in every case (in 74 %
    # strictly), with both satisfying the epipolar equation: the gap is OpenCV's inaccuracy.
    worst, ours_worse = 0.0, 0
    for seed in range(5):
        scene, res, rng = setup(seed)
        for (i, j) in ((0, 1), (0, 2), (1, 2)):
            a, b = scene.matches(i, j, 1.0, rng)
            obs = np.full((len(a), 3, 2), np.nan)
            obs[:, i], obs[:, j] = a, b
            pc = threeview.triangulate(res, obs, parallel=False)
            F = F_cv(res.cameras[i], res.cameras[j])
            na, nb = (r[0] for r in cv2.correctMatches(F, a[None], b[None]))
            worst = max(worst, np.abs(pc.corrected[:, i] - na).max(), np.abs(pc.corrected[:, j] - nb).max())
            ours = np.sum((pc.corrected[:, i] - a) ** 2, 1) + np.sum((pc.corrected[:, j] - b) ** 2, 1)
            theirs = np.sum((na - a) ** 2, 1) + np.sum((nb - b) ** 2, 1)
            ours_worse += int(np.sum(ours > theirs * (1 + 1e-9)))
    assert worst < 1e-2, worst
    assert ours_worse == 0


def test_three_view_correction_is_the_constrained_minimum():
    scene, res, rng = setup(3)
    obs = np.stack([scene.matches(0, 1, 1.0, rng)[0], scene.matches(1, 2, 1.0, rng)[0], scene.matches(0, 2, 1.0, rng)[1]], axis=1)
    pc = threeview.triangulate(res, obs)
    Fs = {(i, j): F_cv(res.cameras[i], res.cameras[j]) for i, j in ((0, 1), (0, 2), (1, 2))}
    s = 1000.0  # pixels scaled for the optimiser
    for k in range(25):
        x0 = obs[k].ravel() / s

        def cons(z):
            p = np.c_[z.reshape(3, 2) * s, np.ones(3)]
            return [p[j] @ F @ p[i] for (i, j), F in Fs.items()]

        out = optimize.minimize(lambda z: np.sum((z - x0) ** 2), x0, method="SLSQP",
                                constraints={"type": "eq", "fun": cons}, options={"ftol": 1e-16, "maxiter": 500})
        theirs = np.sqrt(out.fun / 3) * s
        assert max(abs(c) for c in cons(out.x)) < 1e-6
        assert pc.error_px[k] <= theirs * (1 + 1e-6) + 1e-9, (pc.error_px[k], theirs)
        assert np.isclose(pc.error_px[k], theirs, rtol=1e-4)


def test_triangulation_reprojection_no_worse_than_opencv_and_least_squares():
    scene, res, rng = setup(4)
    a, b = scene.matches(0, 1, 1.0, rng)
    obs = np.full((len(a), 3, 2), np.nan)
    obs[:, 0], obs[:, 1] = a, b
    pc = threeview.triangulate(res, obs)
    P0, P1 = res.cameras[0].P, res.cameras[1].P
    Xh = cv2.triangulatePoints(P0, P1, pc.corrected[:, 0].T, pc.corrected[:, 1].T)
    X = (Xh[:3] / Xh[3]).T

    def reproj(X, P, x):
        p = (P @ np.c_[X, np.ones(len(X))].T).T
        return np.linalg.norm(p[:, :2] / p[:, 2:3] - x, axis=1)

    ours = np.sqrt((reproj(pc.xyz, P0, a) ** 2 + reproj(pc.xyz, P1, b) ** 2) / 2)
    cv = np.sqrt((reproj(X, P0, a) ** 2 + reproj(X, P1, b) ** 2) / 2)
    assert np.all(ours <= cv + 1e-7)
    # Three views: no worse than minimising the reprojection error over X directly.
    obs3 = np.stack([scene.project(i) + rng.normal(size=(len(scene.points), 2)) for i in range(3)], axis=1)
    pc3 = threeview.triangulate(res, obs3)
    Ps = [c.P for c in res.cameras]
    for k in range(30):
        def r(X):
            return np.concatenate([reproj(X[None], P, obs3[k, v][None]) for v, P in enumerate(Ps)])

        best = optimize.least_squares(r, pc3.xyz[k] * 1.01, xtol=1e-15, ftol=1e-15, gtol=1e-15)
        assert pc3.error_px[k] <= np.sqrt(np.mean(best.fun ** 2)) * (1 + 1e-6) + 1e-9


def test_tracks_colours_and_bad_input():
    scene, res, rng = setup(5)
    kps, ms, _ = all_matches(scene, 0.5, rng)
    # Keypoint 0 of image 0 is matched to keypoints 0 and 4 of image 2: an inconsistent track.
    bad = np.vstack([ms[1], [[0, 4]]])
    img = np.zeros((768, 1024, 3), np.uint8)
    img[..., 0] = 200
    pc = threeview.reconstruct_points(res, kps, [ms[0], bad, ms[2]], images=[img] * 3)
    assert pc.inconsistent_tracks >= 1
    assert pc.colors.shape == (len(pc), 3) and np.all(pc.colors[:, 0] == 200)
    assert "three-view" in repr(pc)
    with pytest.raises(threeview.InvalidInputError, match="matches01"):
        threeview.reconstruct_points(res, kps, [np.array([[0.5, 1.0]]), ms[1], ms[2]])
    with pytest.raises(threeview.InvalidInputError, match="indexes past"):
        threeview.reconstruct_points(res, kps, [np.array([[10**6, 0]]), ms[1], ms[2]])
    with pytest.raises(threeview.InvalidInputError, match="at least 2"):
        threeview.triangulate(res, np.full((1, 3, 2), np.nan))


def test_refine_on_matches_from_numpy_and_its_errors():
    from helpers import observe, scenes

    (scene, rng), = list(scenes(31, 1))
    _, matches = observe(scene, rng, sigma=0.5)
    rots, centres, focals = scene.relative_truth()
    pp = np.array([(scene.image_size[0] - 1) / 2, (scene.image_size[1] - 1) / 2])
    # The truth with 5 % focal errors and a turned camera 2 as the start.
    start = [threeview.Camera(f * s, pp, R, -R @ C) for f, s, R, C in zip(focals, (1.05, 0.95, 1.04), rots, centres)]
    tracks = np.stack([scene.project(v) + rng.normal(scale=0.5, size=(len(scene.points), 2)) for v in range(3)], axis=1)
    fit = threeview.refine_on_matches(start, matches, tracks=tracks, inlier_px=2.0)
    assert isinstance(fit, threeview.EpipolarFit) and len(fit.cameras) == 3 and all(f.dtype == bool for f in fit.inliers)
    got = np.array([c.focal_length for c in fit.cameras])
    # Started 4-5 % off; these views determine the focal lengths to ~1-2 % at 0.5 px.
    assert np.max(np.abs(got / focals - 1)) < 0.03 and fit.rms_px < fit.rms_start_px
    # The standard deviations (pairwise matches only) cover the errors.
    std = np.array(fit.focal_std)
    assert np.all(np.isfinite(std) & (std > 0)) and np.all(np.abs(got / focals - 1) < 3 * std), (got / focals - 1, std)
    everything = [np.ones(len(a), bool) for a, _ in matches]
    held = threeview.refine_on_matches(start, matches, focal="held", initial_inliers=everything, inlier_px=3.0)
    assert [c.focal_length for c in held.cameras] == [c.focal_length for c in start] and held.focal_std == (0.0, 0.0, 0.0)
    # A tight prior (one value for the three cameras) pins the focal lengths; the cost includes it.
    pinned = threeview.refine_on_matches(start, matches, tracks=tracks, inlier_px=2.0, focal_prior=1000.0, focal_prior_log_sigma=1e-6)
    assert np.allclose([c.focal_length for c in pinned.cameras], 1000.0, rtol=1e-3) and pinned.cost > fit.cost
    for bad, what in ((np.array([1000.0, 1000.0]), "focal_prior"), (-5.0, "focal_prior")):
        with pytest.raises(threeview.InvalidInputError, match=what):
            threeview.refine_on_matches(start, matches, focal_prior=bad)
    with pytest.raises(threeview.InvalidInputError, match="loss_scale_px"):
        threeview.refine_on_matches(start, matches, loss_scale_px=1e-200)
    with pytest.raises(threeview.InvalidInputError, match="focal"):
        threeview.refine_on_matches(start, matches, focal="fixed")
    with pytest.raises(threeview.InvalidInputError, match="tracks"):
        threeview.refine_on_matches(start, matches, tracks=tracks[:, :2])
    with pytest.raises(threeview.InvalidInputError, match="tracks"):
        threeview.refine_on_matches(start, matches, tracks=np.full((5, 3, 2), np.nan))
    with pytest.raises(threeview.InvalidInputError, match="initial_inliers"):
        threeview.refine_on_matches(start, matches, initial_inliers=[np.ones(3, bool)] * 3)
    with pytest.raises(threeview.TooFewMatchesError):
        threeview.refine_on_matches(start, [(m[0][:5], m[1][:5]) for m in matches])
    with pytest.raises(threeview.InvalidInputError, match="rotation"):
        threeview.refine_on_matches([start[0], start[1], start[2]._replace(R=start[2].R * 1.1)], matches)
