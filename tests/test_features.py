"""The feature stage (``threeview.features``): SIFT one image per thread with OpenCV's threads
restored, exactly OpenCV's keypoints and descriptors, the core's matcher and the robust F per
pair."""

import numpy as np
import pytest

pytest.importorskip("cv2")

from threeview import features  # noqa: E402
from threeview.errors import InvalidInputError  # noqa: E402
from threeview.render import corner_scene  # noqa: E402


@pytest.fixture(scope="module")
def scene():
    return corner_scene()


def test_detect_images_gives_the_features_of_detect_one_by_one_and_restores_opencv_threads(scene, monkeypatch):
    import cv2

    images = list(scene.images)
    masks = [np.ones(im.shape[:2], np.uint8) for im in images]
    masks[1][:, : images[1].shape[1] // 3] = 0
    before = cv2.getNumThreads()
    alone = [features.detect(im, mask=m, max_size=None) for im, m in zip(images, masks)]
    together = features.detect_images(images, masks=masks, max_size=None)
    assert cv2.getNumThreads() == before
    for a, b in zip(alone, together):
        assert len(a.keypoints) > 100
        assert np.array_equal(a.keypoints, b.keypoints) and np.array_equal(a.descriptors, b.descriptors)
    # Inside, OpenCV runs without its own workers; afterwards, and after a failure, the caller's
    # setting is back.
    seen = []
    detect = features.detect

    def spy(image, **kw):
        seen.append(cv2.getNumThreads())
        return detect(image, **kw)

    monkeypatch.setattr(features, "detect", spy)
    monkeypatch.setattr(features, "usable_cores", lambda: 2)
    features.detect_images(images[:2], max_size=None)
    assert seen == [1, 1] and cv2.getNumThreads() == before
    # More cores than images: OpenCV keeps its threads for the cores ours leave free.
    monkeypatch.setattr(features, "usable_cores", lambda: 64)
    seen.clear()
    features.detect_images(images[:2], max_size=None)
    assert seen == [before, before]
    monkeypatch.setattr(features, "usable_cores", lambda: 2)
    with pytest.raises(InvalidInputError):
        features.detect_images(images, masks=[masks[0], masks[1], masks[2][:10]])
    assert cv2.getNumThreads() == before


def test_concurrent_detect_images_restore_the_callers_opencv_threads(scene, monkeypatch):
    import cv2
    from concurrent.futures import ThreadPoolExecutor

    images = list(scene.images)
    before = cv2.getNumThreads()
    monkeypatch.setattr(features, "usable_cores", lambda: 2)
    cv2.setNumThreads(3)
    try:
        with ThreadPoolExecutor(3) as pool:
            runs = list(pool.map(lambda _: features.detect_images(images, max_size=None), range(3)))
        assert cv2.getNumThreads() == 3
    finally:
        cv2.setNumThreads(before)
    for run in runs[1:]:
        assert all(np.array_equal(a.keypoints, b.keypoints) for a, b in zip(runs[0], run))


def test_detect_keypoints_are_opencvs_keypoint_coordinates(scene):
    import cv2

    image = scene.images[0]
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    sift = cv2.SIFT_create(nfeatures=features.N_FEATURES, contrastThreshold=features.CONTRAST_THRESHOLD)
    kps, desc = sift.detectAndCompute(grey, None)
    # The pixel-centre mapping of detect at scale 1, on each KeyPoint's own (x, y).
    expected = (np.array([k.pt for k in kps], np.float64) + 0.5) / 1.0 - 0.5
    feats = features.detect(image, max_size=None)
    assert len(kps) > 100 and np.array_equal(feats.keypoints, expected) and np.array_equal(feats.descriptors, desc)
    blank = features.detect(np.zeros((64, 64), np.uint8))
    assert blank.keypoints.shape == (0, 2) and blank.descriptors.shape == (0, 128)


def test_reconstruct_and_the_view_graph_share_the_matches_and_the_f_of_each_pair(scene):
    from threeview import pipeline
    from threeview.views import PAIRS
    from threeview.sfm.viewgraph import verify_pair

    rec = pipeline.reconstruct(list(scene.images), max_size=None, mode="paper")
    for report, (i, j) in zip(rec.pairs, PAIRS):
        m, F, inliers = verify_pair(rec.features[i], rec.features[j], threshold=1.0, seed=0)
        assert len(m) > 100 and np.array_equal(m, report.all_matches)
        assert np.array_equal(F, report.F) and np.array_equal(m[inliers], report.inlier_matches)
        assert np.array_equal(features.pair_fundamental(rec.features[i], rec.features[j], m).F, F)


def test_dataset_matches_are_opencv_sifts_at_its_defaults(scene):
    """``datasets.sift_matches`` runs the feature stage at full size with OpenCV's default
    contrast threshold: OpenCV's own keypoints of the ratio-test matches."""
    import cv2

    from threeview.datasets import sift_matches
    from threeview.matching import mutual_ratio_matches

    grey = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in scene.images[:2]]
    sift = cv2.SIFT_create(nfeatures=8000)
    (k1, d1), (k2, d2) = (sift.detectAndCompute(g, None) for g in grey)
    m = mutual_ratio_matches(d1, d2)
    a, b = sift_matches(*grey)
    assert len(m) > 100
    assert np.array_equal(a, [k1[i].pt for i in m[:, 0]]) and np.array_equal(b, [k2[j].pt for j in m[:, 1]])
