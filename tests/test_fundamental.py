"""Fundamental matrices: the ML (EFNS) estimate against a brute-force constrained optimisation
and against OpenCV + PoseLib; the robust estimator on real images with ground truth."""

import os
import sys
from pathlib import Path

import numpy as np
import pytest

import threeview
from helpers import scenes

cv2 = pytest.importorskip("cv2")
poselib = pytest.importorskip("poselib")
optimize = pytest.importorskip("scipy.optimize")

# The data sets live beside the repository (../shared/data); THREEVIEW_DATA overrides.
DATA = Path(os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def geometric_error(F, a, b):
    """Total squared reprojection error of F on the matches: the iterated optimal correction
    (numpy, written independently of the Rust core), checked against cv2.correctMatches."""
    s = 1000.0
    S = np.diag([s, s, 1.0])
    G = S @ F.T @ S  # (x, G x') = 0 in units of s
    x = np.c_[a / s, np.ones(len(a))]
    y = np.c_[b / s, np.ones(len(b))]
    xh, yh = x.copy(), y.copy()
    xt, yt = np.zeros_like(x), np.zeros_like(y)
    for _ in range(50):
        u = yh @ G.T  # G x'^
        v = xh @ G  # G^T x^
        pu, pv = u.copy(), v.copy()
        pu[:, 2] = pv[:, 2] = 0
        lam = (np.sum(x * u, 1) + np.sum(yt * v, 1)) / (np.sum(pu * pu, 1) + np.sum(pv * pv, 1))
        xt, yt = lam[:, None] * pu, lam[:, None] * pv
        xh, yh = x - xt, y - yt
    return float(np.sum(xt[:, :2] ** 2 + yt[:, :2] ** 2) * s * s)


def test_ml_estimate_is_the_brute_force_constrained_minimum():
    for seed, (scene, rng) in enumerate(scenes(61, 5, n_points=15)):
        a, b = scene.matches(0, 1, 1.0, rng)
        ours = threeview.fundamental_optimal(a, b)
        assert ours.converged
        e_ours = geometric_error(ours.F, a, b)
        assert np.isclose(np.sqrt(e_ours / 30), ours.rms_px, rtol=1e-6)
        # Gold standard: P = [I | 0], P' and the 3-D points free, from a perturbed start.
        U, _, Vt = np.linalg.svd(ours.F)
        e2 = U[:, 2]
        tx = np.array([[0, -e2[2], e2[1]], [e2[2], 0, -e2[0]], [-e2[1], e2[0], 0]])
        P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
        P2 = np.hstack([tx @ ours.F, e2[:, None]]) + rng.normal(scale=1e-3, size=(3, 4))
        X = cv2.triangulatePoints(P1, P2, a.T, b.T)
        X = (X[:3] / X[3]).T

        def residuals(z):
            P = z[:12].reshape(3, 4)
            Xs = z[12:].reshape(-1, 3)
            p1 = Xs[:, :2] / Xs[:, 2:3]
            q = (P @ np.c_[Xs, np.ones(len(Xs))].T).T
            return np.r_[(p1 - a).ravel(), (q[:, :2] / q[:, 2:3] - b).ravel()]

        def jacobian(z):
            # Analytic: MINPACK's forward differences took 16 s a scene for the same minimum.
            P = z[:12].reshape(3, 4)
            Xs = z[12:].reshape(-1, 3)
            n = len(Xs)
            h = np.c_[Xs, np.ones(n)]
            q = h @ P.T
            J = np.zeros((4 * n, 12 + 3 * n))
            for i in range(n):
                X, Y, Z = Xs[i]
                cols = slice(12 + 3 * i, 15 + 3 * i)
                J[2 * i:2 * i + 2, cols] = [[1 / Z, 0, -X / Z**2], [0, 1 / Z, -Y / Z**2]]
                q0, q1, q2 = q[i]
                for k, qk in ((0, q0), (1, q1)):
                    row = 2 * n + 2 * i + k
                    J[row, 4 * k:4 * k + 4] = h[i] / q2
                    J[row, 8:12] = -qk * h[i] / q2**2
                    J[row, cols] = (P[k, :3] * q2 - qk * P[2, :3]) / q2**2
            return J

        best = optimize.least_squares(residuals, np.r_[P2.ravel(), X.ravel()], jac=jacobian, method="lm", xtol=1e-15, ftol=1e-15,
                                      gtol=1e-15, max_nfev=20000)
        e_gold = float(np.sum(best.fun ** 2))
        assert e_ours <= e_gold * (1 + 1e-6), (seed, e_ours, e_gold)


def test_ml_estimate_no_worse_than_opencv_8point_plus_poselib_refinement():
    to_8point, to_poselib = [], []
    for scene, rng in scenes(62, 30, n_points=100):
        a, b = scene.matches(0, 1, 1.0, rng)
        ours = threeview.fundamental_optimal(a, b)
        F8, _ = cv2.findFundamentalMat(a, b, cv2.FM_8POINT)
        Fp, _ = poselib.estimate_fundamental(a, b, {"max_epipolar_error": 5.0}, {"max_iterations": 1000})
        e_ours = geometric_error(ours.F, a, b)
        e_8, e_p = geometric_error(F8, a, b), geometric_error(Fp, a, b)
        assert e_ours <= min(e_8, e_p) * (1 + 1e-7), (e_ours, e_8, e_p)
        to_8point.append(e_8 / e_ours)
        to_poselib.append(e_p / e_ours)
    # The linear 8-point leaves a measurable excess (median 1.2 % at 1 px); PoseLib's nonlinear
    # refinement (Sampson error) comes within 1 % of the ML minimum.
    assert np.median(to_8point) > 1.005, np.median(to_8point)
    assert 1.0 <= np.median(to_poselib) < 1.01, np.median(to_poselib)


def test_exact_data_and_the_cv2_call_shape():
    (scene, rng), = list(scenes(63, 1, n_points=60))
    a, b = scene.matches(0, 1)
    F, mask, info = threeview.find_fundamental(a, b, 1.0, 0.999, 1000)
    F_true = scene.fundamental(0, 1)
    d = min(np.linalg.norm(F / np.linalg.norm(F) - F_true), np.linalg.norm(F / np.linalg.norm(F) + F_true))
    assert d < 1e-10 and mask.all() and info.num_inliers == 60
    y = np.c_[b, np.ones(60)]
    x = np.c_[a, np.ones(60)]
    assert np.abs(np.sum(y * (x @ F.T), axis=1)).max() < 1e-9  # x2^T F x1 = 0
    with pytest.raises(threeview.TooFewMatchesError):
        threeview.find_fundamental(a[:5], b[:5])
    with pytest.raises(threeview.InvalidInputError, match="points2"):
        threeview.find_fundamental(a, b[:10])


def _require_data():
    if not (DATA / "strecha").exists():
        if os.environ.get("CI"):
            pytest.fail(f"test data missing in CI: {DATA}")
        pytest.skip(f"Strecha data not found at {DATA} (the real-image tests need ../shared/data)")


def test_real_images_accuracy_matches_the_peers():
    _require_data()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from compare_fundamental_real import epipolar_error_vs_truth, load, sampson
    from threeview.datasets import fundamental_from_cameras, sift_matches

    scene = DATA / "strecha" / "fountain-P11"
    (im1, c1), (im2, c2) = load(scene, "0004.jpg"), load(scene, "0005.jpg")
    a, b = sift_matches(im1, im2)
    assert len(a) > 500
    F_gt = fundamental_from_cameras(c1, c2)
    F, mask, info = threeview.find_fundamental(a, b, 1.0, 0.999, 10000)
    Fc, mc = cv2.findFundamentalMat(a, b, cv2.USAC_MAGSAC, 1.0, 0.999, 10000)
    # Matches consistent with the ground truth are inliers of our F, and as many as OpenCV's.
    gt_inliers = sampson(F_gt, a, b) < 1.0
    assert np.mean(mask[gt_inliers]) > 0.95
    assert info.num_inliers >= 0.99 * mc.sum()
    # Fit to its own inliers no worse than OpenCV's MAGSAC F to its inliers.
    ours_fit = np.mean(sampson(F, a[mask], b[mask]))
    assert ours_fit <= 1.05 * np.mean(sampson(Fc, a[mc.ravel() > 0], b[mc.ravel() > 0]))
    # Against the truth: points that satisfy F_gt exactly lie within 1 px of our epipolar lines
    # (measured 0.58 px; OpenCV's MAGSAC F: 0.10 px on this pair).
    ours_vs_truth = epipolar_error_vs_truth(F / np.linalg.norm(F), F_gt, c1.size)
    assert ours_vs_truth < 1.0, ours_vs_truth
