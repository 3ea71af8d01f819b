"""Inputs checked before any work: three images as arrays or paths (read by threeview.images),
masks, every option of pipeline.reconstruct and of the CLI, images that do not overlap, and
focal lengths no camera can have."""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import threeview
from threeview import inputs, pipeline
from threeview.cameras import Camera
from threeview.errors import DegenerateConfigurationError, InvalidInputError, TooFewMatchesError

DATA = Path(os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
GREY = np.random.default_rng(0).integers(0, 255, (120, 160), dtype=np.uint8)


def refused(argument: str, images=None, **kw):
    """reconstruct(...) raises InvalidInputError naming ``argument`` at once (before SIFT)."""
    start = time.perf_counter()
    with pytest.raises(InvalidInputError) as info:
        pipeline.reconstruct([GREY] * 3 if images is None else images, **kw)
    assert time.perf_counter() - start < 1.0, "the check came after the work"
    assert info.value.argument == argument and f"invalid {argument}" in str(info.value), str(info.value)
    return str(info.value)


def test_bad_images_are_refused_with_the_argument_named():
    refused("images", images=[GREY] * 2)
    refused("images", images="a.jpg")
    refused("images[1]", images=[GREY, None, GREY])
    assert "float32" in refused("images[0]", images=[GREY.astype(np.float32)] + [GREY] * 2)
    refused("images[2]", images=[GREY, GREY, np.full((120, 160), np.nan)])
    refused("images[0]", images=[np.zeros((0, 0), np.uint8), GREY, GREY])
    refused("images[0]", images=[np.zeros((20, 200), np.uint8), GREY, GREY])
    refused("images[1]", images=[GREY, np.zeros((4, 120, 160), np.uint8), GREY])
    assert "no such file" in refused("images[0]", images=["/nonexistent.jpg", GREY, GREY])


def test_masks_must_be_one_or_three_of_the_image_size(tmp_path):
    import cv2

    ok = np.ones((120, 160), np.uint8)
    assert "got 2" in refused("masks", masks=[ok, ok])
    assert "does not match image 0" in refused("masks", masks=np.ones((60, 80), np.uint8))
    assert "no pixel" in refused("masks", masks=np.zeros((120, 160), np.uint8))
    refused("masks", masks=tmp_path / "none.png")
    path = tmp_path / "m.png"
    cv2.imwrite(str(path), 255 * ok)
    assert len(inputs.as_masks(path, [(160, 120)] * 3)) == 3
    assert len(inputs.as_masks([ok, ok, ok], [(160, 120)] * 3)) == 3


@pytest.mark.parametrize("argument, kw", [
    ("threshold", dict(threshold=-1)), ("threshold", dict(threshold=float("nan"))),
    ("n_features", dict(n_features=-5)), ("n_features", dict(n_features=3)), ("n_features", dict(n_features=2**40)),
    ("contrast_threshold", dict(contrast_threshold=1.5)), ("max_size", dict(max_size=-5)), ("max_size", dict(max_size=4)),
    ("seed", dict(seed=-1)), ("names", dict(names=["a"])), ("mode", dict(mode="fast")),
    ("known_focal", dict(known_focal=float("nan"))), ("focal_prior", dict(focal_prior=float("inf"))),
    ("focal_prior", dict(focal_prior=[100.0, 200.0])), ("focal_prior", dict(focal_prior=0.5)),
    ("known_focal", dict(known_focal=1e6)), ("focal_prior", dict(focal_prior=100.0, known_focal=100.0)),
    ("principal_point", dict(principal_point=(float("nan"), 3))), ("principal_point", dict(principal_point=(500, 50))),
    ("principal_point", dict(principal_point=(1, 2, 3))), ("same_camera", dict(same_camera="yes")),
])
def test_bad_options_are_refused_before_any_work(argument, kw):
    refused(argument, **kw)


def test_same_camera_needs_one_size():
    refused("same_camera", images=[GREY, GREY, GREY[:100]], same_camera=True)


def test_core_iteration_bounds_beyond_an_integer_are_typed():
    from helpers import observe, scenes

    scene, rng = next(scenes(0, 1))
    Fs, matches = observe(scene, rng)
    with pytest.raises(InvalidInputError, match="max_iterations"):
        threeview.decompose(*Fs, *matches, image_size=scene.image_size, max_iterations=2**70)
    with pytest.raises(InvalidInputError, match="max_iterations"):
        threeview.refine.RefineOptions(max_iterations=2**70).validate()


def test_implausible_focal_lengths_are_no_result():
    cams = [Camera(f, np.zeros(2), np.eye(3), np.zeros(3)) for f in (2123.0, 7.9e-111, 4.2e-40)]
    with pytest.raises(DegenerateConfigurationError, match="camera 1 a focal length of 7.9e-111 px"):
        inputs.check_focal_lengths(cams, [(1000, 800)] * 3)
    inputs.check_focal_lengths([cams[0]] * 3, [(1000, 800)] * 3)
    with pytest.raises(DegenerateConfigurationError):
        inputs.check_focal_lengths([Camera(float("nan"), np.zeros(2), np.eye(3), np.zeros(3))] * 3, [(1000, 800)] * 3)


def test_chance_inliers_do_not_support_a_fundamental_matrix():
    with pytest.raises(TooFewMatchesError, match=r"pair \(0, 2\): the matches do not support a fundamental matrix \(12 of 140 inliers\)"):
        inputs.check_inlier_support((0, 2), 140, 12)
    inputs.check_inlier_support((0, 1), 140, 60)
    inputs.check_inlier_support((0, 1), 18, 15)


def test_images_of_three_different_scenes_are_refused(tmp_path):
    root = DATA / "strecha"
    paths = [root / "fountain-P11" / "images" / "0005.jpg", root / "Herz-Jesus-P8" / "images" / "0003.jpg",
             root / "castle-P19" / "images" / "0008.jpg"]
    if not all(p.exists() for p in paths):
        if os.environ.get("CI"):
            pytest.fail(f"test data missing in CI: {root}")
        pytest.skip(f"Strecha data not found at {root}")
    with pytest.raises(TooFewMatchesError, match="do not support a fundamental matrix|matches, at least 8"):
        pipeline.reconstruct(paths, max_size=640, n_features=3000)


def test_cli_options_fail_at_once_and_leave_no_folder(tmp_path):
    img = tmp_path / "a.png"
    import cv2

    cv2.imwrite(str(img), GREY)
    for option in (["--known-focal", "nan"], ["--principal-point", "nan", "1"], ["--threshold", "-1"], ["--max-size", "-5"],
                   ["--focal-prior", "inf"], ["--iterations", "0"], ["--loss-scale", "0"], ["--quiet", "--verbose"]):
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "threeview.cli", "reconstruct", str(img), str(img), str(img),
                               "-o", str(tmp_path / "out"), *option], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert f"invalid {option[0]}" in proc.stderr, (option, proc.stderr)
        assert time.perf_counter() - start < 20
        assert not (tmp_path / "out").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]
