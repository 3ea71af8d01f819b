"""Images and points through a known lens (threeview.warp): the point maps are exact inverses,
agree with pycolmap's own camera models through the pixel convention, a warped image puts its
dots where the point map says, and a lens that folds inside the image is refused."""

import numpy as np
import pytest

from threeview.errors import InvalidInputError
from threeview.export import from_colmap_pixels, to_colmap_pixels
from threeview.warp import Division, SimpleRadial, distort_points, half_diagonal, undistort_points, warp

pycolmap = pytest.importorskip("pycolmap")

# A 1536 x 1024 image (the benchmarks' Strecha size) with an off-centre principal point.
W, H = 1536, 1024
F, C = 1380.0, (759.8, 503.4)
LENSES = [SimpleRadial(F, C, k1) for k1 in (-0.15, -0.08, 0.0, 0.05)] + \
         [Division(F, C, lam, half_diagonal(W, H)) for lam in (-0.25, -0.1, 0.05)]


def image_points(rng, n=2000):
    """Random pixels of the image, its four corners and the principal point itself."""
    corners = [[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1]]
    return np.vstack([rng.uniform([0, 0], [W - 1, H - 1], (n, 2)), corners, [C]])


@pytest.mark.parametrize("lens", LENSES, ids=lambda c: f"{c.model}-{c.distortion}")
def test_distort_and_undistort_are_inverses(lens):
    rng = np.random.default_rng(0)
    x = image_points(rng)
    assert np.abs(distort_points(undistort_points(x, lens), lens) - x).max() < 1e-9
    assert np.abs(undistort_points(distort_points(x, lens), lens) - x).max() < 1e-9
    moved = np.abs(distort_points(x, lens) - x).max()
    assert (moved > 5) if lens.distortion != 0 else (moved < 1e-12)  # the corners move (~60 px at k1 = -0.15)


@pytest.mark.parametrize("lens", LENSES, ids=lambda c: f"{c.model}-{c.distortion}")
def test_points_agree_with_pycolmaps_camera_model(lens):
    cam = lens.pycolmap_camera(W, H)
    assert cam.model.name == lens.model and np.allclose(cam.params, lens.params, rtol=0, atol=0)
    rng = np.random.default_rng(1)
    x_u = image_points(rng)
    rays = (x_u - C) / F
    # pycolmap projects a ray to COLMAP's pixels (centre of the first pixel at 0.5).
    x_d = from_colmap_pixels(cam.img_from_cam(np.column_stack([rays, np.ones(len(rays))])))
    assert np.abs(x_d - distort_points(x_u, lens)).max() < 1e-9
    # ... and lifts them back, SIMPLE_RADIAL by COLMAP's own iterative undistortion.
    back = cam.cam_from_img(to_colmap_pixels(x_d))
    assert np.abs(back * F + C - undistort_points(x_d, lens)).max() < 1e-6


def test_params_are_in_colmaps_order_and_pixels():
    assert SimpleRadial(F, C, -0.08).params == (F, C[0] + 0.5, C[1] + 0.5, -0.08)
    s = half_diagonal(W, H)
    assert s == pytest.approx(np.hypot(W, H) / 2)
    assert Division(F, C, -0.1, s).params[3] == pytest.approx(-0.1 * (F / s) ** 2)


def dots(size, centres, sigma=2.0):
    """A float image of Gaussian dots at ``centres`` (pixel centres at integers)."""
    ys, xs = np.mgrid[0:size[1], 0:size[0]]
    img = np.zeros((size[1], size[0]), np.float32)
    for cx, cy in centres:
        img += 200 * np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2 * sigma**2))
    return img


def centroid(img, at, radius=8):
    x0, y0 = np.round(at).astype(int)
    win = img[y0 - radius:y0 + radius + 1, x0 - radius:x0 + radius + 1].astype(np.float64)
    ys, xs = np.mgrid[y0 - radius:y0 + radius + 1, x0 - radius:x0 + radius + 1]
    return np.array([(win * xs).sum(), (win * ys).sum()]) / win.sum()


@pytest.mark.parametrize("lens", [SimpleRadial(500.0, (321.0, 236.5), -0.15), SimpleRadial(500.0, (321.0, 236.5), 0.05),
                                  Division(500.0, (321.0, 236.5), -0.2, half_diagonal(640, 480))],
                         ids=lambda c: f"{c.model}-{c.distortion}")
def test_a_warped_dot_lies_where_distort_points_puts_it(lens):
    size = (640, 480)
    # The input's pinhole has fx != fy (as Strecha's K): the warp resamples it to the lens's one focal length.
    K = np.array([[498.0, 0, 319.5], [0, 502.0, 239.5], [0, 0, 1]])
    rng = np.random.default_rng(2)
    grid = np.array([[x, y] for x in np.linspace(60, 580, 9) for y in np.linspace(60, 420, 7)])
    centres = grid + rng.uniform(-0.5, 0.5, grid.shape)
    out, mask = warp(dots(size, centres), K, lens)
    assert out.shape == (480, 640) and out.dtype == np.float32
    rays = np.column_stack([centres, np.ones(len(centres))]) @ np.linalg.inv(K).T
    truth = distort_points(rays[:, :2] / rays[:, 2:] * lens.focal_length + lens.principal_point, lens)
    err = np.hypot(*(np.array([centroid(out, t) for t in truth]) - truth).T)
    assert err.max() < 0.1
    # Barrel distortion brings in rays from outside the input at the corners: masked and black
    # there; pincushion distortion samples the input only (but for a row or two at the edge,
    # where the lens's principal point and focal length differ from K's).
    assert mask[240, 320] == 1 and not out[mask == 0].any()
    assert (mask[0, 0] == 0 and mask[-1, -1] == 0) if lens.distortion < 0 else mask.mean() > 0.99


def test_a_colour_image_keeps_its_channels_and_dtype():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    K = np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
    out, mask = warp(img, K, SimpleRadial(150.0, (79.5, 59.5), 0.0))
    assert out.dtype == np.uint8 and out.shape == img.shape and mask.all()
    assert np.array_equal(out, img)  # k1 = 0 and the same camera: every source is a pixel centre


def test_a_lens_that_folds_inside_the_image_is_refused():
    # k1 = -0.15 folds at |u_d| = 2 / (3 sqrt(0.45)) = 0.994: inside the image for f = 800 px.
    lens = SimpleRadial(800.0, C, -0.15)
    K = np.array([[800.0, 0, C[0]], [0, 800.0, C[1]], [0, 0, 1]])
    with pytest.raises(InvalidInputError, match="k1 = -0.15") as err:
        warp(np.zeros((H, W), np.uint8), K, lens)
    assert err.value.argument == "k1"
    # The points themselves: beyond the fold undistorting has no answer and distorting turns back.
    with pytest.raises(InvalidInputError) as err:
        undistort_points([[C[0] + 0.995 * 800, C[1]]], lens)
    assert err.value.argument == "k1"
    with pytest.raises(InvalidInputError):
        distort_points([[C[0] + 1.5 * 800, C[1]]], lens)
    # Just inside the fold (where Newton's steps slow down) both still work and invert each other.
    near = [[C[0] + 0.99 * 800, C[1]], [C[0], C[1] - 0.9937 * 800]]
    assert np.abs(distort_points(undistort_points(near, lens), lens) - near).max() < 1e-9
    with pytest.raises(InvalidInputError) as err:
        warp(np.zeros((H, W), np.uint8), K, Division(800.0, C, 1.2, half_diagonal(W, H)))
    assert err.value.argument == "lam"
    # The supported range does not fold at the benchmark's focal length.
    for k1 in (-0.15, 0.05):
        warp(np.zeros((H, W), np.uint8), np.array([[F, 0, C[0]], [0, F, C[1]], [0, 0, 1]]), SimpleRadial(F, C, k1))


def test_bad_lens_values_name_the_argument():
    for make, name in ((lambda: SimpleRadial(-1.0, C, 0.0), "focal_length"), (lambda: SimpleRadial(F, (0.0, np.nan), 0.0), "principal_point"),
                       (lambda: SimpleRadial(F, C, np.inf), "k1"), (lambda: Division(F, C, 0.1, 0.0), "scale")):
        with pytest.raises(InvalidInputError) as err:
            make()
        assert err.value.argument == name
