"""``--camera zoom``: the smooth fit of keyframe focal lengths over the frame index
(``sfm.zoom``) on synthetic estimates, and a short rendered zoom video and its fixed-focal twin
mapped end to end."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom

from threeview.errors import InvalidInputError
from threeview.sfm.calibration import DETERMINED_STD, CameraCalibration
from threeview.sfm.synthetic import zoom_focal
from threeview.sfm.zoom import ZOOM_MIN_CHANGE, ZOOM_P_VALUE, fit_zoom, frame_calibrations

N_FRAMES = 300
KEYFRAMES = np.arange(0, N_FRAMES, 6)  # 50 keyframes, as a 300-frame video's keyframe rule gives about
NOISE = 0.01  # relative standard deviation of a keyframe's estimate, its stated one


def _estimates(truth, seed, noise=NOISE):
    rng = np.random.default_rng(seed)
    return truth[KEYFRAMES] * np.exp(rng.normal(scale=noise, size=len(KEYFRAMES))), np.full(len(KEYFRAMES), noise)


def test_a_ramp_is_found_and_fitted_within_its_uncertainty():
    truth = zoom_focal(N_FRAMES)
    frames = np.arange(N_FRAMES)
    for seed in range(5):
        fit = fit_zoom(KEYFRAMES, *_estimates(truth, seed), (0, N_FRAMES - 1))
        assert fit.zooms, fit.statement()
        focal, std = fit.at(frames)
        z = np.abs(np.log(focal / truth)) / std
        # Normal errors: 99.7 % within 3 sd; the smoothing's bias at the ramps' ends allowed a few frames more.
        assert np.mean(z <= 3.0) >= 0.95, (seed, np.sort(z)[-10:])
        # The zoom in and the zoom out where zoom_focal has them (0.125-0.375 and 0.625-0.825 of
        # the video): around each ramp's middle, not beyond its ends (a half cosine's ends are slow).
        segments = fit.segments(frames)
        assert [s["direction"] for s in segments] == ["in", "out"], segments
        for seg, (a, b) in zip(segments, ((0.125, 0.375), (0.625, 0.825))):
            ends = (a - 0.03) * N_FRAMES, (b + 0.03) * N_FRAMES
            assert ends[0] <= seg["first_frame"] < 0.5 * (a + b) * N_FRAMES < seg["last_frame"] <= ends[1], seg
        assert fit.change == pytest.approx(truth.max() / truth.min() - 1, rel=0.1)


def test_a_constant_focal_length_is_called_zooming_at_most_at_the_tests_rate():
    n_seeds = 300
    calls = 0
    for seed in range(n_seeds):
        f, s = _estimates(np.full(N_FRAMES, 900.0), 1000 + seed)
        fit = fit_zoom(KEYFRAMES, f, s, (0, N_FRAMES - 1))
        calls += fit.zooms
        if not fit.zooms:
            assert "does not change" in fit.statement()
    # At most what ZOOM_P_VALUE allows, with the binomial's 99.9 % upper bound.
    assert calls <= binom.ppf(0.999, n_seeds, ZOOM_P_VALUE), calls


def test_a_change_smaller_than_the_minimum_is_no_zoom():
    # A slow drift of half ZOOM_MIN_CHANGE, measured precisely: significant, yet no zoom.
    truth = 900.0 * np.exp(np.linspace(0.0, np.log1p(0.5 * ZOOM_MIN_CHANGE), N_FRAMES))
    fit = fit_zoom(KEYFRAMES, *_estimates(truth, 3, noise=0.0005), (0, N_FRAMES - 1))
    assert fit.p_value < ZOOM_P_VALUE and not fit.zooms
    assert fit.segments(np.arange(N_FRAMES)) == []


def test_an_outlier_estimate_is_dropped():
    truth = zoom_focal(N_FRAMES)
    f, s = _estimates(truth, 7)
    f[20] *= 1.5
    fit = fit_zoom(KEYFRAMES, f, s, (0, N_FRAMES - 1))
    assert not fit.used[20] and fit.used.sum() >= len(f) - 3
    focal, _ = fit.at([KEYFRAMES[20]])
    assert abs(focal[0] / truth[KEYFRAMES[20]] - 1) < 3 * NOISE


@pytest.mark.parametrize("frames, focal, std", [
    ([0, 5, 10], [500.0, 510.0, 520.0], [0.01] * 3),  # too few estimates
    ([0, 5, 10, 15], [500.0, -510.0, 520.0, 530.0], [0.01] * 4),  # a negative focal length
    ([0, 5, 10, 15], [500.0, np.nan, 520.0, 530.0], [0.01] * 4),
    ([0, 5, 10, 15], [500.0, 510.0, 520.0], [0.01] * 4),  # lengths differ
])
def test_bad_estimates_are_refused(frames, focal, std):
    with pytest.raises(InvalidInputError):
        fit_zoom(frames, focal, std, (0, 20))


def test_many_loose_estimates_do_not_make_a_frame_determined():
    """Estimates of 3 % each, one every frame: the fit's own standard deviation falls under 1 %
    by their count alone, but neighbouring keyframes share pairs, so no frame is determined."""
    truth = zoom_focal(N_FRAMES)
    frames = np.arange(N_FRAMES)
    rng = np.random.default_rng(0)
    fit = fit_zoom(frames, truth * np.exp(rng.normal(scale=0.03, size=N_FRAMES)), np.full(N_FRAMES, 0.03), (0, N_FRAMES - 1))
    assert (fit.at(frames)[1] <= DETERMINED_STD).any()
    assert not fit.determined(frames).any()


def test_each_frame_gets_a_camera_held_at_the_fit():
    truth = zoom_focal(N_FRAMES)
    fit = fit_zoom(KEYFRAMES, *_estimates(truth, 1), (0, N_FRAMES - 1))
    between = [f for f in range(N_FRAMES) if f not in set(KEYFRAMES)]
    own = [CameraCalibration([v], 1.0, 0.01, False) for v in range(len(KEYFRAMES))]
    cals = frame_calibrations(fit, own, list(KEYFRAMES), between, len(KEYFRAMES))
    assert [c.images for c in cals] == [[v] for v in range(N_FRAMES)]
    focal, std = fit.at([*KEYFRAMES, *between])
    assert np.allclose([c.prior for c in cals], focal) and all(c.hold_prior for c in cals)
    determined = [c.determined for c in cals]
    assert determined == list(fit.determined([*KEYFRAMES, *between])) and any(determined)
    assert not any(d and s > DETERMINED_STD for d, s in zip(determined, std))  # never beyond the fit's own bound
    assert "zoom fit" in cals[0].statement


def test_zoom_options_are_checked(tmp_path):
    from threeview.sfm import SfmOptions, sfm

    with pytest.raises(InvalidInputError, match="known_focal"):
        SfmOptions(camera="zoom", known_focal=500.0)
    cv2 = pytest.importorskip("cv2")
    folder = tmp_path / "photos"
    folder.mkdir()
    for k in range(3):
        cv2.imwrite(str(folder / f"{k}.png"), np.full((48, 64, 3), 40 * k, np.uint8))
    with pytest.raises(InvalidInputError, match="needs a video"):
        sfm(folder, tmp_path / "out", SfmOptions(camera="zoom", verbose=False))


# A short rendered video, a quarter of zoom_video's focal lengths at 320 x 240 (they scale with
# the image), and its fixed-focal twin. SIMPLE_PINHOLE: the renderer has no lens distortion. The
# lens stage still runs and must find none (it once found 15 px at the fixed-focal twin's corners,
# +0.079 +- 0.0004, by measuring the epipolar errors in undistorted pixels).
VIDEO_FRAMES, VIDEO_SIZE, VIDEO_ZOOM = 60, (320, 240), (280.0, 560.0, 360.0)


def _mapped(tmp_path, focal):
    pytest.importorskip("pycolmap")
    from threeview.sfm import SfmOptions, sfm
    from threeview.sfm.synthetic import write_video, zoom_video

    frames, _ = zoom_video(VIDEO_FRAMES, VIDEO_SIZE, focal=focal, texture_px=512)
    video = write_video(frames, tmp_path / "video.avi")
    return sfm(video, tmp_path / "out", SfmOptions(camera="zoom", camera_model="SIMPLE_PINHOLE", n_features=2000, max_size=None,
                                                   verbose=False))


def test_a_rendered_zoom_video_gets_a_focal_length_per_frame(tmp_path):
    result = _mapped(tmp_path, VIDEO_ZOOM)
    zoom = result.report["zoom"]
    assert zoom["zooms"] and zoom["mapped_as"].startswith("zoom")
    assert [s["direction"] for s in zoom["segments"]] == ["in", "out"]
    frames = zoom["frames"]
    assert [e["frame"] for e in frames] == list(range(VIDEO_FRAMES))
    assert result.report["frames_registered"] == VIDEO_FRAMES
    assert result.model.num_cameras() == VIDEO_FRAMES
    truth = zoom_focal(VIDEO_FRAMES, VIDEO_ZOOM)
    mapped = np.array([e["mapped_focal_length"] for e in frames])
    fitted = np.array([e["focal_length"] for e in frames])
    assert np.allclose(mapped, fitted, rtol=1e-9)  # held at the fit
    error = np.abs(np.log(fitted / truth))
    std = np.array([e["rel_std"] for e in frames])
    assert np.mean(error <= 3 * std) >= 0.95, np.sort(error / std)[-5:]
    assert np.median(error) < DETERMINED_STD
    assert (tmp_path / "out" / "focal_zoom.png").stat().st_size > 0


def test_a_rendered_fixed_focal_video_is_one_camera(tmp_path):
    result = _mapped(tmp_path, (360.0, 360.0, 360.0))
    zoom = result.report["zoom"]
    assert not zoom["zooms"] and "does not change" in zoom["statement"] and zoom["mapped_as"].startswith("single")
    assert zoom["segments"] == [] and zoom["frames_determined"] is None
    assert result.model.num_cameras() == 1 and len(result.calibrations) == 1
    assert result.report["frames_registered"] == VIDEO_FRAMES
    assert result.report["options"]["camera"] == "zoom"
    (lens,) = result.report["lenses"]
    assert lens["doubt"] is None and abs(lens["division_lambda"]) < 3 * lens["division_lambda_std"] + 0.01, lens["statement"]
