"""Bad input to ``threeview.sfm.read_inputs``: too few images, an unreadable or tiny file, a
static video, a video of tiny frames."""

from __future__ import annotations

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from threeview.errors import InvalidInputError  # noqa: E402
from threeview.render import procedural_texture  # noqa: E402
from threeview.sfm import read_inputs  # noqa: E402

from helpers import write_video  # noqa: E402


def test_static_video_is_rejected(tmp_path):
    rng = np.random.default_rng(0)
    frame = cv2.resize(procedural_texture(rng, size=(256, 256)), (160, 120))
    path = tmp_path / "static.avi"
    write_video(path, (np.clip(frame + rng.normal(scale=1.0, size=frame.shape), 0, 255).astype(np.uint8) for _ in range(12)),
                (160, 120))
    with pytest.raises(InvalidInputError, match="no motion"):
        read_inputs(path)


def test_too_few_images_is_a_typed_error(tmp_path):
    for k in range(2):
        cv2.imwrite(str(tmp_path / f"{k}.png"), np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(InvalidInputError, match="at least 3"):
        read_inputs(tmp_path)


def test_a_folder_with_an_unreadable_or_tiny_image_is_refused_naming_the_first(tmp_path):
    """The images are checked in parallel, the error is still the first bad file's, in order."""
    for k in range(3):
        cv2.imwrite(str(tmp_path / f"a{k}.png"), np.full((64, 64, 3), 40 * k, np.uint8))
    (tmp_path / "b_broken.jpg").write_text("not a JPEG")
    cv2.imwrite(str(tmp_path / "c_tiny.png"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(InvalidInputError, match=r"b_broken\.jpg: not an image file OpenCV can read"):
        read_inputs(tmp_path)
    (tmp_path / "b_broken.jpg").unlink()
    with pytest.raises(InvalidInputError, match=r"c_tiny\.png: 10x10 pixels is too small"):
        read_inputs(tmp_path)
    (tmp_path / "c_tiny.png").unlink()
    assert read_inputs(tmp_path).sizes == [(64, 64)] * 3


def test_a_video_of_frames_too_small_for_sift_is_refused_naming_it(tmp_path):
    rng = np.random.default_rng(0)
    path = write_video(tmp_path / "tiny.avi", (rng.integers(0, 255, (24, 40, 3), dtype=np.uint8) for _ in range(6)), (40, 24))
    with pytest.raises(InvalidInputError, match=r"invalid video .*tiny\.avi: 40x24 pixels is too small") as info:
        read_inputs(path)
    assert info.value.argument == str(path)


def test_a_folder_of_links_names_its_images_by_the_links(tmp_path):
    """Links into two folders (two scenes) keep their own names, not their targets'."""
    rng = np.random.default_rng(1)
    links = tmp_path / "links"
    links.mkdir()
    for scene in ("a", "b"):
        (tmp_path / scene).mkdir()
        for k in range(2):
            target = tmp_path / scene / f"{k}.png"
            cv2.imwrite(str(target), cv2.resize(procedural_texture(rng, size=(128, 128)), (96, 96)))
            (links / f"{scene}__{k}.png").symlink_to(target)
    images = read_inputs(links)
    assert images.names == ["a__0.png", "a__1.png", "b__0.png", "b__1.png"]
    assert images.folder == links
