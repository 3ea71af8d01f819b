"""The BLAS matcher against OpenCV's brute-force matcher, which it replaces."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

import threeview
from threeview.matching import ROWS_PER_BLOCK, mutual_ratio_matches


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
    # More rows than one block, a partial last block; half of b are noisy copies of rows of a.
    a = sift_like(rng, 2 * ROWS_PER_BLOCK + 137)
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
