"""The image pipeline on the rendered scene: robust initialisation against the paper's."""

import numpy as np
import pytest

pytest.importorskip("cv2")

from threeview import pipeline  # noqa: E402
from threeview.initialiser import OPTIONS, chosen_candidate, initialise  # noqa: E402
from threeview.views import PAIRS  # noqa: E402
from threeview.render import corner_scene  # noqa: E402
from threeview.synthetic import rotation_angle_deg  # noqa: E402


@pytest.fixture(scope="module")
def scene():
    return corner_scene()


def focal_error(cameras, scene) -> float:
    _, _, focals = scene.relative_truth()
    return max(abs(c.focal_length / f - 1) for c, f in zip(cameras, focals))


def test_rendered_images_match_their_cameras(scene):
    # The pipeline's pair 1-2 (well conditioned) self-calibrates to the rendered focal lengths.
    rec = pipeline.reconstruct(list(scene.images), max_size=None, mode="paper")
    _, _, focals = scene.relative_truth()
    text = rec.pairs[2].two_view
    f1, f2 = (float(part.split("=")[1]) for part in text.split(", "))
    assert abs(f1 / focals[1] - 1) < 0.01 and abs(f2 / focals[2] - 1) < 0.01, text
    assert all(r.mean_sampson_px < 0.5 for r in rec.pairs)


def test_robust_initialisation_beats_the_inconsistent_pair(scene):
    paper = pipeline.reconstruct(list(scene.images), max_size=None, mode="paper")
    robust = pipeline.reconstruct(list(scene.images), max_size=None)
    # The near-fixating pair 0-2 has an ill-determined F that pulls Eq. (5) with the paper's
    # equal weights; the robust initialiser (which can leave that pair out, and places camera 2
    # by pair 1-2's own pose with its distance from the tracks) meets the demo's 1 % / 0.2 deg
    # target and is closer than the paper's method, whatever the latter's error.
    rots, centres, _ = scene.relative_truth()
    assert focal_error(robust.cameras.cameras, scene) < min(0.01, focal_error(paper.cameras.cameras, scene))
    assert max(rotation_angle_deg(c.R, R) for c, R in zip(robust.cameras.cameras, rots)) < 0.2
    assert np.linalg.norm(robust.cameras.cameras[2].centre - centres[2]) < 0.05
    scores = np.array([c.score for c in robust.candidates])
    chosen = chosen_candidate(robust.candidates)
    assert "without pair 02" in [c.label for c in robust.candidates]
    assert np.isfinite(scores).sum() >= 8 and chosen.score < 0.5 < scores[0]
    assert any(n.endswith(f"chosen: {chosen.label}") for n in robust.notes)
    assert robust.initial_reliable, robust.notes
    # Refinement reaches the truth from either start.
    for rec in (paper, robust):
        pipeline.refine(rec)
        assert focal_error(rec.refinement.cameras, scene) < 0.005
        assert max(rotation_angle_deg(c.R, R) for c, R in zip(rec.refinement.cameras, rots)) < 0.1


def test_the_best_candidates_are_refined_on_the_matches_and_the_lowest_cost_wins(scene):
    rec = pipeline.reconstruct(list(scene.images), max_size=None)
    refined = [c for c in rec.candidates if c.label.endswith("refined on matches")]
    # The best candidates, then the restarts from the focal grid (shared, then free).
    assert len(refined) == OPTIONS["refined_candidates"] + len(OPTIONS["focal_starts"])
    assert all(c.focal_std is not None and np.isfinite(c.cost) for c in refined)
    assert sum(c.label.startswith("focal start") for c in refined) == len(OPTIONS["focal_starts"])
    chosen = chosen_candidate(rec.candidates)
    assert sum(c.chosen for c in rec.candidates) == 1
    # The lowest-cost refinement wins, refined once more with the tracks transfer matching adds.
    winner = min(refined, key=lambda c: c.cost)
    assert chosen.label == f"{winner.label}, with transfer tracks"
    assert all(len(a) >= len(b) for a, b in zip(chosen.inlier_matches, winner.inlier_matches))
    assert sum(map(len, chosen.inlier_matches)) > sum(map(len, winner.inlier_matches))
    rots, _, focals = scene.relative_truth()
    assert focal_error(rec.cameras.cameras, scene) < 0.002
    assert max(rotation_angle_deg(c.R, R) for c, R in zip(rec.cameras.cameras, rots)) < 0.05
    # Every start from 0.7 to 1.4 f0 reaches the same minimum on this well-posed scene.
    assert max(abs(c.cost / winner.cost - 1) for c in refined) < 1e-3
    # Its focal lengths are well determined by the matches, and its reselected inliers are
    # what the points and the pair reports use.
    assert max(chosen.focal_std) < 0.005
    assert all(r.refined_inlier_matches is not None and len(r.refined_inlier_matches) >= 0.95 * r.inliers for r in rec.pairs)
    assert rec.points.keypoint_ids.shape[0] > 0


def test_focal_prior_is_a_candidate_and_reported(scene):
    _, _, focals = scene.relative_truth()
    rec = pipeline.reconstruct(list(scene.images), max_size=None, focal_prior=focals * 1.2)
    labels = [c.label for c in rec.candidates]
    assert "focal prior" in labels and "focal prior, scale from tracks" in labels
    prior = rec.candidates[labels.index("focal prior")]
    assert np.allclose(prior.focal_lengths, focals * 1.2)
    # A 20 % wrong prior explains the matches worse than the data's own focal lengths.
    assert not chosen_candidate(rec.candidates).label.startswith("focal prior")
    assert focal_error(rec.cameras.cameras, scene) < 0.01


def test_inconsistent_fundamental_matrices_fall_back_to_the_focal_sweep_and_say_so():
    import threeview
    from threeview.synthetic import random_scene

    rng = np.random.default_rng(8)
    scene = random_scene(rng, n_points=300)
    n = len(scene.points)
    kps = [scene.project(i) + rng.normal(scale=0.5, size=(n, 2)) for i in range(3)]
    links = [np.c_[np.arange(n), np.arange(n)]] * 3
    Fs = [threeview.fundamental_8point(kps[i], kps[j]) for i, j in PAIRS]
    # Two of the three F's replaced by the F of an unrelated motion: no two pairs agree.
    for k in (0, 2):
        other = random_scene(rng, n_points=300)
        Fs[k] = other.fundamental(*PAIRS[k])
    pp = [((scene.image_size[0] - 1) / 2, (scene.image_size[1] - 1) / 2)] * 3
    cams, cloud, cands = initialise(Fs, kps, links, image_sizes=[scene.image_size] * 3, principal_points=pp)
    labels = [c.label for c in cands]
    assert any(label.startswith("focal sweep") for label in labels)
    reliable, reasons = cams.reliable, cams.warnings
    assert not reliable and any("do not fit its fundamental matrix" in r for r in reasons)
    assert any("RMS reprojection error" in r for r in reasons)


def test_known_focal_lengths_are_used_by_every_candidate_and_held_in_refinement(scene):
    from threeview.refine import RefineOptions

    _, _, focals = scene.relative_truth()
    rec = pipeline.reconstruct(list(scene.images), max_size=None, known_focal=focals)
    found = [c for c in rec.candidates if c.focal_lengths is not None]
    assert found and all(np.allclose(c.focal_lengths, focals) for c in found)
    assert not any(c.label.startswith("focal sweep") for c in rec.candidates)
    rots, _, _ = scene.relative_truth()
    assert max(rotation_angle_deg(c.R, R) for c, R in zip(rec.points.cameras, rots)) < 0.2
    pipeline.refine(rec, RefineOptions(refine_focal_length=False))
    assert np.allclose(rec.refinement.focal_lengths, focals)
