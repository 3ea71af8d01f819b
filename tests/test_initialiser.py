"""The core initialiser through Python: numpy in, the result objects out, typed errors."""

import numpy as np
import pytest

import threeview
from threeview.initialiser import OPTIONS, chosen_candidate, initialise
from threeview.synthetic import random_scene
from threeview.views import PAIRS


def synthetic(seed=3, n=300, outliers=0.3):
    """Keypoints of a random scene with 0.5 px noise, random descriptors per point, and pair
    matches with a fraction of random wrong ones; each pair's inliers by threeview's robust F."""
    rng = np.random.default_rng(seed)
    scene = random_scene(rng, n_points=n)
    kps = [scene.project(v) + rng.normal(scale=0.5, size=(n, 2)) for v in range(3)]
    desc = rng.random((n, 16)).astype(np.float32)
    descriptors = [desc + 0.01 * rng.random((n, 16)).astype(np.float32) for _ in range(3)]
    # Every tenth point is matched in pair 0-1 only: transfer matching can complete its track.
    seen = [np.arange(n), *(2 * [np.flatnonzero(np.arange(n) % 10 != 0)])]
    matches = [np.vstack([np.c_[s, s], rng.integers(0, n, (int(outliers * n), 2))]) for s in seen]
    Fs, inliers = [], []
    for (i, j), m in zip(PAIRS, matches):
        F, mask, _ = threeview.find_fundamental(kps[i][m[:, 0]], kps[j][m[:, 1]], 1.0, 0.999, 10000)
        Fs.append(F)
        inliers.append(m[mask])
    return scene, dict(Fs=Fs, keypoints=kps, inlier_matches=inliers, matches=matches, descriptors=descriptors,
                       image_sizes=[scene.image_size] * 3)


def test_robust_initialiser_end_to_end():
    scene, kw = synthetic()
    cams, cloud, candidates = initialise(kw.pop("Fs"), kw.pop("keypoints"), kw.pop("inlier_matches"), **kw)
    truth = np.array([c.focal_length for c in scene.cameras])
    assert np.max(np.abs(cams.focal_lengths / truth - 1)) < 0.02
    chosen = chosen_candidate(candidates)
    assert sum(c.chosen for c in candidates) == 1 and chosen.label.endswith("with transfer tracks")
    refined = [c for c in candidates if c.label.endswith("refined on matches")]
    assert len(refined) == OPTIONS["refined_candidates"] + len(OPTIONS["focal_starts"])
    # The chosen inliers are index pairs into the keypoints, and no random wrong match survives.
    assert all(m.dtype == np.int64 and m.shape[1] == 2 for m in chosen.inlier_matches)
    wrong = sum(int(np.sum(m[:, 0] != m[:, 1])) for m in chosen.inlier_matches)
    assert wrong <= 0.01 * sum(map(len, chosen.inlier_matches))
    # One verdict: the cameras' reliable flag and its reasons.
    assert cams.reliable == (len(cams.warnings) == 0)
    assert len(cloud) > 0 and cloud.keypoint_ids.shape == (len(cloud), 3)


def test_paper_mode_has_no_candidates():
    _, kw = synthetic(outliers=0.0)
    cams, cloud, candidates = initialise(kw["Fs"], kw["keypoints"], kw["inlier_matches"], image_sizes=kw["image_sizes"], mode="paper")
    assert candidates == [] and len(cloud) > 0


@pytest.mark.parametrize("change, argument", [
    (lambda kw: kw["descriptors"].__setitem__(1, kw["descriptors"][1][:10]), "descriptors1"),
    (lambda kw: kw["matches"].__setitem__(2, np.array([[0, 10**6]])), "matches12"),
    (lambda kw: kw.__setitem__("focal_prior", [1000.0, np.inf, 1000.0]), "focal_prior"),
    (lambda kw: kw.__setitem__("known_focal", -5.0), "known_focal"),
    (lambda kw: kw.__setitem__("inlier_px", 0.0), "inlier_px"),
    (lambda kw: kw.__setitem__("mode", "fast"), "mode"),
])
def test_bad_input_names_the_argument(change, argument):
    _, kw = synthetic(n=60)
    change(kw)
    with pytest.raises(threeview.InvalidInputError) as err:
        initialise(kw.pop("Fs"), kw.pop("keypoints"), kw.pop("inlier_matches"), **kw)
    assert err.value.argument == argument
