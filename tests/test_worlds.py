"""The random worlds' truth is consistent, and the identifiability test flags the known
critical configurations on hand-made cases (threeview.worlds; issue 29)."""

import numpy as np
import pytest

from threeview.synthetic import look_at
from threeview.worlds import (
    FOCAL_RANGE,
    IDENTIFIABLE_STD,
    PATH_KINDS,
    SCENE_KINDS,
    camera,
    identifiability,
    make_world,
    sampson_distances,
    scene_points,
    world_from_cameras,
)

SEEDS = range(6)


@pytest.mark.parametrize("seed", SEEDS)
def test_exact_fundamental_has_zero_epipolar_error_on_noise_free_matches(seed):
    world = make_world(seed)
    checked = 0
    for (i, j), m in world.matches.items():
        a, b = world.pair(i, j, noisy=False)
        if len(a) == 0:
            continue
        F = world.fundamental(i, j)
        ah, bh = np.column_stack([a, np.ones(len(a))]), np.column_stack([b, np.ones(len(b))])
        scale = np.linalg.norm(ah, axis=1) * np.linalg.norm(bh, axis=1)
        assert np.max(np.abs(np.einsum("ij,ij->i", bh, ah @ F.T)) / scale) < 1e-12
        assert np.max(np.abs(sampson_distances(F, a, b))) < 1e-6  # pixels
        checked += 1
    assert checked > 0


@pytest.mark.parametrize("seed", SEEDS)
def test_keypoints_matches_and_truth_agree(seed):
    world = make_world(seed)
    w, h = world.image_size
    assert world.scene in SCENE_KINDS and world.path in PATH_KINDS
    f = world.focal_lengths / w
    assert np.all(f >= FOCAL_RANGE[0] - 1e-9) and np.all(f <= FOCAL_RANGE[1] + 1e-9)
    for v, cam in enumerate(world.cameras):
        assert np.allclose(cam.K[:2, 2], [(w - 1) / 2, (h - 1) / 2])
        ids = world.point_ids[v]
        seen = ids >= 0
        if seen.any():
            X = world.points[ids[seen]]
            assert np.all((cam.R @ X.T + cam.t[:, None])[2] > 0)  # in front
            uv = world.project(v, X)
            assert np.all((uv >= 0) & (uv <= [w - 1, h - 1]))  # inside
            noise = world.keypoints[v][seen] - uv
            assert abs(np.std(noise) / world.noise_px - 1) < 0.3 or seen.sum() < 50
    for (i, j), m in world.matches.items():
        true = world.true_match[(i, j)]
        pi, pj = world.point_ids[i][m[:, 0]], world.point_ids[j][m[:, 1]]
        assert np.array_equal(true, (pi >= 0) & (pi == pj))
        if len(m) > 100:
            assert abs((1 - true.mean()) - world.outlier_share) < 0.1
        # the noisy true matches' Sampson distances are at the noise level
        a, b = world.pair(i, j, inliers_only=True)
        if len(a) > 50:
            rms = np.sqrt(np.mean(sampson_distances(world.fundamental(i, j), a, b) ** 2))
            assert 0.5 < rms / world.noise_px < 1.5


def test_three_view_tracks_exist_and_worlds_are_reproducible():
    a, b = make_world(3), make_world(3)
    assert a.describe() == b.describe()
    assert all(np.array_equal(x, y) for x, y in zip(a.keypoints, b.keypoints))
    # a keypoint of image 0 matched into images 1 and 2, and those two matched to each other
    m01, m02, m12 = (a.matches[p][a.true_match[p]] for p in ((0, 1), (0, 2), (1, 2)))
    to1, to2 = dict(map(tuple, m01)), dict(map(tuple, m02))
    pairs12 = set(map(tuple, m12))
    tracks = [k for k in to1 if k in to2 and (to1[k], to2[k]) in pairs12]
    assert len(tracks) > 20


# ---- identifiability on hand-made cases ----

SIZE = (1024, 768)
FOCALS = (1.0, 1.3, 0.8)  # x width


def hand(centres, targets, *, noise=0.3, rolls=(0.0, 0.1, -0.1), scene="object", seed=0):
    rng = np.random.default_rng(seed)
    X = scene_points(scene, rng, 800)
    cams = [camera(f * SIZE[0], SIZE, c, look_at(np.asarray(c, float), np.asarray(t, float), r))
            for f, c, t, r in zip(FOCALS, centres, targets, rolls)]
    return world_from_cameras(cams, X, SIZE, noise_px=noise, seed=seed)


ZERO = [0.0, 0.0, 0.0]
GENERIC = ([[0, 0, -3], [1.5, 0.3, -2.6], [-1.2, -0.8, -3.3]], [[0.8, 0, 0], [-0.6, 0.5, 0], [0, -0.7, 0.5]])


def std_of(world):
    return identifiability(world, (0, 1, 2))


def test_generic_triplet_is_identifiable():
    idf = std_of(hand(*GENERIC))
    assert all(idf.pairs_used)
    assert np.all(idf.identifiable), idf.focal_std
    assert np.all(idf.separate_std < 3 * idf.focal_std)


def test_forward_motion_is_not_identifiable():
    idf = std_of(hand([[0, 0, -4.0], [0, 0, -3.4], [0, 0, -2.9]], [ZERO] * 3))
    assert not np.any(idf.identifiable)
    assert np.all(idf.focal_std > 1.0)  # more than 100 %: nothing known


def test_pure_translation_parallel_axes_is_not_identifiable():
    idf = std_of(hand([[-1, 0, -3], [0, 0, -3], [1, 0, -3]], [[-1, 0, 0], [0, 0, 0], [1, 0, 0]], rolls=(0, 0, 0)))
    assert not np.any(idf.identifiable)
    assert np.all(idf.focal_std > 1.0)


def test_pure_rotation_is_not_identifiable():
    c = [0.0, 0.0, -3.0]
    idf = std_of(hand([c, c, c], [[0, 0, 0], [0.8, 0.2, 0], [-0.3, 0.7, 0]]))
    assert not any(idf.pairs_used)  # no pair has a translation direction
    assert not np.any(idf.identifiable)


def test_simultaneous_fixation_is_singular_for_separate_fs_and_weak_jointly():
    centres = GENERIC[0]
    fix = hand(centres, [ZERO] * 3)
    generic = hand(*GENERIC)
    f, g = std_of(fix), std_of(generic)
    assert np.all(f.separate_std > 1.0), f.separate_std  # the paper's Eq. 5: singular
    # Jointly (the pairs share one motion, as in the initialiser's refinement) not singular,
    # only weaker than nearby generic aims: at 0.3 px and 800 points it is even below 1 %.
    assert np.all(np.isfinite(f.focal_std)) and np.all(f.focal_std > 2 * g.focal_std)


def test_collinear_centres_with_skew_axes_keep_their_focal_lengths():
    # Collinear centres leave the baselines' ratio to the tracks, not the focal lengths.
    idf = std_of(hand([[-1.2, 0, -3], [0, 0, -3], [1.2, 0, -3]], [[0.8, 0.5, 0], [0, -0.7, 0.6], [-0.8, 0.4, -0.5]], noise=0.2))
    assert np.all(idf.identifiable), idf.focal_std


def test_bound_scales_with_noise():
    w = hand(*GENERIC)
    a, b = identifiability(w, (0, 1, 2), sigma=0.5), identifiability(w, (0, 1, 2), sigma=1.0)
    assert np.allclose(b.focal_std, 2 * a.focal_std, rtol=1e-6)
    assert IDENTIFIABLE_STD == 0.01


def test_track_bound_is_never_above_the_pairwise_bound():
    for world in (hand(*GENERIC), hand(GENERIC[0], [ZERO] * 3)):
        idf = identifiability(world, (0, 1, 2), tracks=True)
        assert np.all(idf.track_std <= idf.focal_std * (1 + 1e-6)), (idf.track_std, idf.focal_std)
    forward = identifiability(hand([[0, 0, -4.0], [0, 0, -3.4], [0, 0, -2.9]], [ZERO] * 3), (0, 1, 2), tracks=True)
    assert np.all(forward.track_std > 1.0)


# The CI-sized seed set of the verdict's benchmark (bench/verdict_random.py): every camera
# called determined is within 2 % of the truth. Seeds fixed; a rule that lets one wrong call
# through fails here (on seeds 0-9, the rule before issue 29 called 10 of 78 wrongly).
CI_SEEDS = range(10)


@pytest.mark.parametrize("seed", CI_SEEDS)
def test_no_camera_called_determined_is_more_than_2_percent_wrong(seed):
    from threeview.sfm.without_images import self_calibrate_world

    world = make_world(seed)
    *_, calibrations = self_calibrate_world(world)
    wrong = [(v, c.focal_length / world.focal_lengths[v] - 1) for v, c in enumerate(calibrations)
             if c.determined and abs(c.focal_length / world.focal_lengths[v] - 1) > 0.02]
    assert not wrong, (world.describe(), wrong, [calibrations[v].statement for v, _ in wrong])
