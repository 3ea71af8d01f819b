"""The pictures: matches.png drawn with OpenCV (lines where the matches are, at most
MATCH_WIDTH pixels wide, grey images too), figures cropped to what is drawn."""

from types import SimpleNamespace

import numpy as np
import pytest

from threeview import plots

cv2 = pytest.importorskip("cv2")


def _pairs(rng, size, n):
    """Keypoints of three images and n matches per pair (keypoint k of one image to k of the other)."""
    w, h = size
    keypoints = [np.c_[rng.uniform(20, w - 20, n), rng.uniform(20, h - 20, n)] for _ in range(3)]
    ids = np.c_[np.arange(n), np.arange(n)]
    pairs = [SimpleNamespace(pair=p, inliers=n, matches=n + 5, mean_sampson_px=0.25, two_view="f=900", inlier_matches=ids)
             for p in ((0, 1), (0, 2), (1, 2))]
    return SimpleNamespace(pairs=pairs, keypoints=keypoints)


@pytest.mark.parametrize("grey", [False, True])
def test_matches_are_drawn_where_the_matches_are(tmp_path, grey):
    rng = np.random.default_rng(1)
    size = (900, 500)  # two side by side: 1800 pixels, drawn at MATCH_WIDTH
    rec = _pairs(rng, size, 12)
    shape = (size[1], size[0]) if grey else (size[1], size[0], 3)
    images = [np.full(shape, 90 + 40 * k, np.uint8) for k in range(3)]
    picture = cv2.imread(str(plots.plot_matches(images, rec, tmp_path / "m.png")), cv2.IMREAD_COLOR)
    scale = plots.MATCH_WIDTH / (2 * size[0])
    panel_h, strip = round(size[1] * scale), round(2.2 * plots.MATCH_TITLE_PX)
    assert picture.shape == (3 * (strip + panel_h) + plots.MATCH_MARGIN, plots.MATCH_WIDTH + 2 * plots.MATCH_MARGIN, 3)
    for row, r in enumerate(rec.pairs):
        i, j = r.pair
        top = (row + 1) * strip + row * panel_h
        panel = picture[top: top + panel_h, plots.MATCH_MARGIN: plots.MATCH_MARGIN + plots.MATCH_WIDTH].astype(int)
        grey_level = [90 + 40 * i, 90 + 40 * j]
        assert abs(panel[2, 2] - grey_level[0]).max() <= 1 and abs(panel[2, -3] - grey_level[1]).max() <= 1
        a, b = rec.keypoints[i] * scale, rec.keypoints[j] * scale + [size[0] * scale, 0]
        for x, y in np.round((a + b) / 2).astype(int):  # each line's middle: coloured, not the grey image
            assert np.ptp(panel[y - 1: y + 2, x - 1: x + 2], axis=2).max() > 60
    assert [p.name for p in tmp_path.iterdir()] == ["m.png"]  # no temporary file left


def test_small_images_get_a_picture_wide_enough_for_the_titles(tmp_path):
    rng = np.random.default_rng(2)
    rec = _pairs(rng, (64, 48), 5)
    images = [np.full((48, 64, 3), 128, np.uint8)] * 3
    picture = cv2.imread(str(plots.plot_matches(images, rec, tmp_path / "m.png")))
    strip = round(2.2 * plots.MATCH_TITLE_PX)
    title = picture[:strip]
    ink = np.flatnonzero((title != 255).any(axis=(0, 2)))
    assert len(ink) and ink[0] >= plots.MATCH_MARGIN - 1 and ink[-1] <= picture.shape[1] - plots.MATCH_MARGIN
    assert picture.shape[1] > 2 * 64 + 2 * plots.MATCH_MARGIN  # the images (unscaled) centred below
    panel = picture[strip: strip + 48]
    x0 = (picture.shape[1] - 128) // 2
    assert (panel[:, x0 + 2] == 128).all() and (panel[:, x0 - 2] == 255).all()


def test_figures_are_cropped_to_what_is_drawn(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    plt, (fig, ax) = plots.new_figure(figsize=(6, 4))
    ax.plot([0, 1], [0, 1])
    ax.set_title("a title")
    picture = cv2.imread(str(plots.save_figure(plt, fig, tmp_path / "f.png")))
    assert picture.shape[0] < 4 * plots.DPI and picture.shape[1] < 6 * plots.DPI
    ink = np.argwhere((picture != 255).any(axis=2))
    pad = plots.CROP_PAD_PX
    assert ink.min(axis=0).tolist() == [pad, pad]
    assert (np.array(picture.shape[:2]) - 1 - ink.max(axis=0)).tolist() == [pad, pad]
