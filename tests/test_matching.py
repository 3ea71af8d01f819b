"""The core matcher against OpenCV's brute-force matcher, which it replaces."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

import threeview
from threeview.matching import mutual_ratio_matches


def brute_force(a, b, ratio):
    bf = cv2.BFMatcher(cv2.NORM_L2)
    fwd = bf.knnMatch(a, b, k=2)
    back = {m.queryIdx: m.trainIdx for m in bf.match(b, a)}
    return {(m.queryIdx, m.trainIdx) for m, n in fwd if m.distance < ratio * n.distance and back[m.trainIdx] == m.queryIdx}


def sift_like(rng, n):
    d = rng.gamma(0.6, 1.0, size=(n, 128))
    return (512.0 * d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


@pytest.mark.parametrize("ratio", [0.6, 0.8, 0.95])
def test_same_matches_as_opencv_brute_force(ratio):
    rng = np.random.default_rng(3)
    # More rows than one of the core's blocks (256), a partial last block; half of b are noisy
    # copies of rows of a.
    a = sift_like(rng, 4 * 256 + 137)
    copies = rng.choice(len(a), 700, replace=False)
    b = np.vstack([a[copies] + rng.normal(0, 25, (700, 128)).astype(np.float32), sift_like(rng, 800)])
    ours = mutual_ratio_matches(a, b, ratio)
    assert ours.dtype == np.int64 and ours.shape[1] == 2
    assert set(map(tuple, ours.tolist())) == brute_force(a, b, ratio)
    if ratio == 0.8:
        planted = set(zip(copies.tolist(), range(700)))
        assert len(planted & set(map(tuple, ours.tolist()))) > 600


def test_degenerate_inputs():
    rng = np.random.default_rng(0)
    assert mutual_ratio_matches(sift_like(rng, 1), sift_like(rng, 50)).shape == (0, 2)
    # uint8 descriptors (another extractor) are accepted.
    a = rng.integers(0, 255, (300, 128), dtype=np.uint8)
    assert len(mutual_ratio_matches(a, a[::-1].copy())) == 300
    with pytest.raises(threeview.InvalidInputError, match="descriptors"):
        mutual_ratio_matches(sift_like(rng, 10), sift_like(rng, 10)[:, :64])
    bad = sift_like(rng, 10)
    bad[3, 7] = np.nan
    with pytest.raises(threeview.InvalidInputError, match="NaN"):
        mutual_ratio_matches(bad, sift_like(rng, 10))


def test_transfer_completes_pair_matches_into_three_view_tracks():
    from threeview.matching import TRANSFER_RADIUS, transfer_matches
    from threeview.synthetic import random_scene

    rng = np.random.default_rng(11)
    scene = random_scene(rng, n_points=400)
    n = len(scene.points)
    cams = [threeview.Camera(c.focal_length, c.K[:2, 2], c.R, c.t) for c in scene.cameras]
    base = sift_like(rng, n)
    keypoints, descriptors, index_of = [], [], []
    for v in range(3):
        pts = scene.project(v) + rng.normal(0, 0.3, (n, 2))
        desc = base + rng.normal(0, 20, base.shape).astype(np.float32)
        extra_pts = rng.uniform(0, scene.image_size[0], (300, 2))
        extra_desc = sift_like(rng, 300)
        if v == 2:
            # Decoys for points 200-219: the same descriptor 1 px away (ambiguous, like a
            # repeated window of a facade).
            extra_pts[:20] = pts[200:220] + [1.0, 0.0]
            extra_desc[:20] = desc[200:220]
        order = rng.permutation(n + 300)
        all_pts, all_desc = np.vstack([pts, extra_pts])[order], np.vstack([desc, extra_desc])[order]
        inverse = np.empty_like(order)
        inverse[order] = np.arange(len(order))
        keypoints.append(all_pts)
        descriptors.append(all_desc)
        index_of.append(inverse[:n])  # keypoint index of each 3-D point
    seen_by_all = np.arange(200)
    matches = [np.stack([index_of[0], index_of[1]], axis=1),
               np.stack([index_of[0][seen_by_all], index_of[2][seen_by_all]], axis=1),
               np.stack([index_of[1][seen_by_all], index_of[2][seen_by_all]], axis=1)]
    added = transfer_matches(cams, keypoints, descriptors, matches, inlier_px=1.0)
    # The decoys lie within the search radius of where their points project in view 2.
    decoy_keys = inverse[n:n + 20]  # view 2's permutation: extra keypoints 0-19
    assert np.all(np.linalg.norm(keypoints[2][decoy_keys] - scene.project(2)[200:220], axis=1) < TRANSFER_RADIUS * 1.0)
    assert len(added[0]) == 0
    for (i, j), new in zip(((0, 2), (1, 2)), added[1:]):
        truth = {(index_of[i][p], index_of[j][p]) for p in range(200, n)}
        decoys = {(index_of[i][p], index_of[j][p]) for p in range(200, 220)}
        got = set(map(tuple, new.tolist()))
        assert got <= truth, "a transferred match is wrong"
        assert not got & decoys, "an ambiguous (decoy) keypoint was matched"
        # About a tenth are beyond the pair's 90th-percentile descriptor distance.
        assert len(got) >= 0.8 * 180, len(got)
    # It is the decoys that stop points 200-219: moved out of the radius, most of them match.
    moved = keypoints[2].copy()
    moved[decoy_keys] += [50.0, 0.0]
    freed = transfer_matches(cams, [keypoints[0], keypoints[1], moved], descriptors, matches, inlier_px=1.0)
    for (i, j), new in zip(((0, 2), (1, 2)), freed[1:]):
        decoyed = {(index_of[i][p], index_of[j][p]) for p in range(200, 220)}
        assert len(set(map(tuple, new.tolist())) & decoyed) >= 15
    # The completed matches link into three-view tracks.
    completed = [np.vstack([m, a]) for m, a in zip(matches, added)]
    cloud = threeview.reconstruct_points(cams, keypoints, completed)
    assert ((cloud.keypoint_ids >= 0).all(axis=1)).sum() >= 200 + 0.8 * 180 and cloud.inconsistent_tracks == 0
    # Bad input is a typed error; no matches is no new match.
    with pytest.raises(threeview.InvalidInputError, match="descriptors2"):
        transfer_matches(cams, keypoints, [descriptors[0], descriptors[1], descriptors[2][:10]], matches)
    with pytest.raises(threeview.InvalidInputError, match="inlier_px"):
        transfer_matches(cams, keypoints, descriptors, matches, inlier_px=0.0)
    empty = transfer_matches(cams, keypoints, descriptors, [np.zeros((0, 2), np.int64)] * 3)
    assert all(e.shape == (0, 2) for e in empty)
