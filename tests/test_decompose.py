"""The three-view decomposition through the Python API, against an independent numpy
implementation of the conventions (threeview.synthetic)."""

import numpy as np
import pytest

import threeview
from helpers import errors, observe, scenes, solve
from threeview.synthetic import rotation_angle_deg


def test_exact_data_recovers_three_different_focal_lengths_and_poses():
    worst = np.zeros(3)
    for scene, rng in scenes(1, 300):
        Fs, m = observe(scene, rng)
        res = solve(scene, Fs, m)
        worst = np.maximum(worst, errors(res, scene))
    # focal relative, rotation in degrees, centres relative to |C1| = 1
    assert worst[0] < 1e-8 and worst[1] < 1e-7 and worst[2] < 1e-8, worst


def test_result_is_a_consistent_pycolmap_style_reconstruction():
    (scene, rng), = list(scenes(2, 1))
    Fs, m = observe(scene, rng)
    res = solve(scene, Fs, m)
    c0 = res.cameras[0]
    assert np.allclose(c0.R, np.eye(3)) and np.allclose(c0.t, 0)
    assert np.isclose(np.linalg.norm(res.cameras[1].centre), 1.0)
    for c in res.cameras:
        assert np.allclose(c.R @ c.R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(c.R), 1.0)
        assert c.P.shape == (3, 4) and np.allclose(c.P, c.K @ c.cam_from_world)
    # The recovered cameras reproduce the input epipolar geometry: x_j^T F x_i = 0.
    for (i, j), (a, b) in zip(((0, 1), (0, 2), (1, 2)), m):
        ci, cj = res.cameras[i], res.cameras[j]
        R = cj.R @ ci.R.T
        t = cj.t - R @ ci.t
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        F = np.linalg.inv(cj.K).T @ tx @ R @ np.linalg.inv(ci.K)
        res_ep = np.abs(np.einsum("ni,ij,nj->n", np.c_[b, np.ones(len(b))], F, np.c_[a, np.ones(len(a))]))
        assert res_ep.max() < 1e-9 * np.linalg.norm(F) * 1e6


def test_opencv_shapes_and_dtypes_are_accepted():
    (scene, rng), = list(scenes(3, 1))
    Fs, m = observe(scene, rng)
    ref = solve(scene, Fs, m)
    m_cv = [(a.reshape(-1, 1, 2).astype(np.float32), b.reshape(-1, 1, 2).astype(np.float32)) for a, b in m]
    m_n4 = [np.hstack([a, b]) for a, b in m]
    for mm in (m_cv, m_n4):
        res = solve(scene, [F.astype(np.float32).astype(np.float64) for F in Fs], mm)
        assert np.allclose(res.focal_lengths, ref.focal_lengths, rtol=1e-6)


def test_exactly_fixating_pair_two_view_fails_three_view_exact():
    for scene, rng in scenes(4, 50, fixate=(0, 2)):
        Fs, m = observe(scene, rng)
        res = solve(scene, Fs, m)
        assert max(errors(res, scene)) < 1e-6
        with pytest.raises(threeview.DegenerateConfigurationError, match="fixating"):
            threeview.two_view(Fs[1], *m[1], image_size=scene.image_size, cameras=(0, 2))


def test_nearly_fixating_pair_with_noise_three_view_beats_two_view():
    e3, e2 = [], []
    for scene, rng in scenes(5, 120, fixate=(0, 2)):
        Fs, m = observe(scene, rng, sigma=0.3)
        f_true = scene.cameras[0].focal_length
        try:
            res = solve(scene, Fs, m)
        except threeview.ThreeViewError:
            continue
        e3.append(abs(res.cameras[0].focal_length - f_true) / f_true)
        try:
            tv = threeview.two_view(Fs[1], *m[1], image_size=scene.image_size, cameras=(0, 2))
            e2.append(abs(tv.focal_lengths[0] - f_true) / f_true)
        except threeview.ThreeViewError:
            e2.append(1.0)  # the paper's convention for a failure: f = 0
    assert len(e3) >= 90
    assert np.median(e3) * 3 < np.median(e2), (np.median(e3), np.median(e2))


@pytest.mark.parametrize("mode", ["equal", "equal-project"])
def test_equal_focal_modes_recover_a_shared_focal_length(mode):
    for scene, rng in scenes(6, 50, focal_lengths=[900.0] * 3):
        Fs, m = observe(scene, rng)
        res = solve(scene, Fs, m, focal_mode=mode)
        assert np.allclose(res.focal_lengths, 900.0, rtol=1e-8)
        assert max(errors(res, scene)) < 1e-6


def test_f0_does_not_change_exact_results_and_little_noisy_ones():
    for scene, rng in scenes(7, 20):
        Fs, m = observe(scene, rng)
        default = max(scene.image_size)
        f = np.array([solve(scene, Fs, m, f0=s * default).focal_lengths for s in (0.5, 1.0, 2.0)])
        assert np.max(np.abs(f - f[1]) / f[1]) < 1e-8
    # With noise the unweighted cost of Eq. (5) depends on f0: docs/conventions.md quotes these
    # medians over 200 scenes at 0.5 and 1 px, the change staying below the estimation error.
    for sigma, most in ((0.5, 0.03), (1.0, 0.05)):
        changes, errs = [], []
        for scene, rng in scenes(70 + int(10 * sigma), 200):
            Fs, m = observe(scene, rng, sigma=sigma)
            default = max(scene.image_size)
            try:
                results = [solve(scene, Fs, m, f0=s * default) for s in (0.5, 1.0, 2.0)]
            except threeview.ThreeViewError:
                continue
            f = np.array([r.focal_lengths for r in results])
            changes.append(np.max(np.abs(f - f[1]) / f[1]))
            errs += [errors(r, scene)[0] for r in results]
        assert len(changes) >= 150, len(changes)
        assert np.median(changes) < most, (sigma, np.median(changes))
        assert np.median(changes) < np.median(errs), (sigma, np.median(changes), np.median(errs))


def test_repr_and_warnings_are_readable():
    (scene, rng), = list(scenes(8, 1, fixate=(0, 1, 2)))
    Fs, m = observe(scene, rng)
    res = solve(scene, Fs, m)
    text = repr(res)
    assert "camera 0" in text and "camera 2" in text
    assert any("poorly determined" in w for w in res.warnings), res.warnings
    assert res.focal.condition > 1e6


def test_paper_single_start_and_paper_sign_rule_run():
    """The paper's method exactly (one start at f0, Eq. 12 with Rules 1-2, plain alternation)."""
    paper = {"sign_rule": "paper", "multi_start": False, "accelerate": False}
    for scene, rng in scenes(9, 40):
        Fs, m = observe(scene, rng)
        b = solve(scene, Fs, m, **paper)
        assert max(errors(b, scene)) < 1e-7, errors(b, scene)
    same_basin, only_multi = 0, 0
    # f = 400 px with f0 = 1024 px: x = 5.6 is far from the paper's start x = 0.
    for scene, rng in scenes(10, 60, focal_lengths=[400.0] * 3):
        Fs, m = observe(scene, rng, sigma=0.5)
        try:
            a = solve(scene, Fs, m)
        except threeview.ThreeViewError:
            continue
        try:
            b = solve(scene, Fs, m, **paper)
        except threeview.ThreeViewError:
            only_multi += 1  # the single start ran into the boundary x = -1
            continue
        # More starts never end at a higher cost of Eq. (5) than the paper's single start.
        assert a.focal.cost <= b.focal.cost * (1 + 1e-9) + 1e-15
        if np.allclose(a.focal_lengths, b.focal_lengths, rtol=1e-8):
            same_basin += 1
            # Same focal lengths: both sign rules pick the same signs, and the plain alternation
            # reaches the accelerated fixed point in at least as many sweeps.
            assert max(rotation_angle_deg(ca.R, cb.R) for ca, cb in zip(a.cameras, b.cameras)) < 1e-5
            assert b.motion.iterations >= a.motion.iterations
    assert same_basin >= 20 and only_multi >= 10, (same_basin, only_multi)


def test_pair_weights_leave_a_pair_out_and_stay_exact():
    from helpers import errors, observe, scenes

    for scene, rng in scenes(11, 20):
        Fs, matches = observe(scene, rng)
        for k in range(3):
            w = [1.0, 1.0, 1.0]
            w[k] = 0.0
            mw = [1.0, 1.0, 1.0]
            mw[k] = 1e-3
            try:
                res = threeview.decompose(*Fs, *matches, image_size=scene.image_size, pair_weights=w, motion_pair_weights=mw)
            except threeview.DegenerateConfigurationError:
                continue  # the two remaining pairs may fixate
            ef, er, et = errors(res, scene)
            assert ef < 1e-7 and er < 1e-6 and et < 1e-6, (k, ef, er, et)


def test_bad_pair_weights_are_typed_errors():
    from helpers import observe, scenes

    scene, rng = next(scenes(12, 1))
    Fs, matches = observe(scene, rng)
    for kw, arg in (({"pair_weights": (0, 0, 1)}, "pair_weights"), ({"pair_weights": (1, -1, 1)}, "pair_weights"),
                    ({"pair_weights": (1, 1)}, "pair_weights"), ({"motion_pair_weights": (1, 0, 1)}, "motion_pair_weights"),
                    ({"motion_pair_weights": (1, float("nan"), 1)}, "motion_pair_weights")):
        with pytest.raises(threeview.InvalidInputError) as e:
            threeview.decompose(*Fs, *matches, image_size=scene.image_size, **kw)
        assert e.value.argument == arg


def test_known_focal_lengths_give_the_motion_and_a_consistency_cost():
    from helpers import errors, observe, scenes

    for scene, rng in scenes(13, 10):
        Fs, matches = observe(scene, rng)
        _, _, focals = scene.relative_truth()
        res = threeview.decompose(*Fs, *matches, image_size=scene.image_size, focal_lengths=focals)
        ef, er, et = errors(res, scene)
        assert ef < 1e-12 and er < 1e-7 and et < 1e-7
        assert res.focal.cost < 1e-12
        wrong = threeview.decompose(*Fs, *matches, image_size=scene.image_size, focal_lengths=focals * 1.3)
        assert wrong.focal.cost > 1e3 * max(res.focal.cost, 1e-15)
        assert np.allclose(wrong.focal_lengths, focals * 1.3)
    for bad in (0.0, -5.0, (1.0, 2.0), float("nan")):
        with pytest.raises(threeview.InvalidInputError, match="focal_lengths"):
            threeview.decompose(*Fs, *matches, image_size=scene.image_size, focal_lengths=bad)


def test_two_view_with_known_focal_lengths_gives_the_exact_pose():
    from helpers import observe, scenes
    from threeview.synthetic import rotation_angle_deg

    for scene, rng in scenes(14, 10):
        Fs, matches = observe(scene, rng)
        for k, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
            ci, cj = scene.cameras[i], scene.cameras[j]
            tv = threeview.two_view(Fs[k], *matches[k], image_size=scene.image_size, cameras=(i, j),
                                    focal_lengths=(ci.focal_length, cj.focal_length))
            rel = cj.R @ ci.R.T
            t = cj.t - rel @ ci.t
            assert rotation_angle_deg(tv.R, rel) < 1e-7 and np.linalg.norm(tv.t - t / np.linalg.norm(t)) < 1e-8
    with pytest.raises(threeview.InvalidInputError, match="focal_lengths"):
        threeview.two_view(Fs[0], *matches[0], image_size=scene.image_size, focal_lengths=(100.0, -1.0))
