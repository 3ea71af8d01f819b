"""The one image and mask reader (``threeview.images``), for every command: arrays checked,
files decoded strictly in their stored pixel order, masks as 0/1, and sfm's photo sets read
through it (a truncated file or the same image under two names refused before any work)."""

import subprocess
import sys
import time

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from threeview import images  # noqa: E402
from threeview.errors import InvalidInputError  # noqa: E402
from threeview.inputs import as_images  # noqa: E402
from threeview.sfm import read_inputs  # noqa: E402

GREY = np.random.default_rng(0).integers(0, 255, (120, 160), dtype=np.uint8)


def textured(seed: int, shape=(240, 320, 3)) -> np.ndarray:
    return cv2.GaussianBlur(np.random.default_rng(seed).integers(0, 255, shape, dtype=np.uint8), (5, 5), 0)


def test_images_as_uint16_rgba_and_paths_are_read(tmp_path):
    assert images.as_image(GREY.astype(np.uint16) * 257, "x", "x").dtype == np.uint8
    assert np.array_equal(images.as_image(np.dstack([GREY] * 4), "x", "x"), np.dstack([GREY] * 3))
    path = tmp_path / "a.png"
    cv2.imwrite(str(path), GREY)
    arrays, names = as_images([path, str(path), path])
    assert names == ["a.png"] * 3 and arrays[0].shape == (120, 160, 3)


def test_image_files_are_read_in_their_stored_pixel_order_as_colmap_reads_them(tmp_path):
    """A JPEG tagged EXIF orientation 6 (shown rotated by a quarter turn): the reader, and so
    sfm's photo sets, keep the stored 400 x 300 pixels, as pycolmap's Bitmap does, not
    OpenCV's default upright 300 x 400."""
    from PIL import Image

    pycolmap = pytest.importorskip("pycolmap")
    stored = np.zeros((300, 400, 3), np.uint8)
    stored[:, :100] = 255
    image = Image.fromarray(stored)
    exif = image.getexif()
    exif[0x0112] = 6
    path = tmp_path / "portrait.jpg"
    image.save(path, exif=exif.tobytes())
    assert cv2.imread(str(path)).shape == (400, 300, 3)  # OpenCV's default turns it
    bitmap = pycolmap.Bitmap.read(str(path), as_rgb=True)
    img = images.read_image(path)
    assert img.shape == (bitmap.height, bitmap.width, 3) == (300, 400, 3)
    assert img[:, :100].mean() > 200 and img[:, 200:].mean() < 50
    for k, turn in ((1, Image.Transpose.ROTATE_90), (2, Image.Transpose.ROTATE_270)):
        image.transpose(turn).save(tmp_path / f"other{k}.jpg", exif=exif.tobytes())
    assert read_inputs(tmp_path, exif=False).sizes == [(300, 400), (300, 400), (400, 300)]


def test_truncated_and_corrupt_files_are_refused(tmp_path):
    big = textured(1, (600, 800, 3))
    for suffix in (".jpg", ".png"):
        whole = tmp_path / f"whole{suffix}"
        cv2.imwrite(str(whole), big)
        cut = tmp_path / f"cut{suffix}"
        cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
        assert cv2.imread(str(cut)) is not None or suffix == ".png"  # OpenCV alone returns a partial JPEG
        with pytest.raises(InvalidInputError, match="truncated or corrupt"):
            images.read_image(cut)
        with pytest.raises(InvalidInputError, match="truncated or corrupt"):
            images.read_mask(cut, "mask", "mask")
        if suffix == ".jpg":  # a file the run wrote or checked: OpenCV alone decodes it
            assert images.read_image(cut, strict=False).shape == big.shape
        assert images.read_image(whole).shape == big.shape
    text = tmp_path / "t.jpg"
    text.write_text("hello")
    with pytest.raises(InvalidInputError, match="not an image file"):
        images.read_image(text)


def test_masks_are_read_as_zero_and_one_from_files_and_arrays(tmp_path):
    mask = np.zeros((120, 160), np.uint8)
    mask[20:100, 30:130] = 200
    path = tmp_path / "m.png"
    cv2.imwrite(str(path), mask)
    for given in (path, str(path), mask, mask.astype(float) / 255):
        read = images.read_mask(given, "mask", "mask", size=(160, 120))
        assert read.dtype == np.uint8 and np.array_equal(read, (mask > 0).astype(np.uint8))
    with pytest.raises(InvalidInputError, match=r"invalid masks\[2\]: 160x120 does not match image 2 \(80x60\)"):
        images.read_mask(path, "masks[2]", "masks", size=(80, 60), image="image 2")
    with pytest.raises(InvalidInputError, match="no pixel is marked usable"):
        images.read_mask(np.zeros((40, 40)), "mask", "mask")
    with pytest.raises(InvalidInputError, match=r"expected an \(H, W\) numeric array"):
        images.read_mask(np.ones((40, 40, 3)), "mask", "mask")
    with pytest.raises(InvalidInputError, match="no such file") as info:
        images.read_mask(tmp_path / "none.png", "mask", "mask")
    assert info.value.argument == "mask"


def test_pixel_digest_tells_identical_pixels_apart_from_others():
    a = textured(2)
    assert images.pixel_digest(a) == images.pixel_digest(a.copy())
    b = a.copy()
    b[0, 0, 0] ^= 1
    assert images.pixel_digest(b) != images.pixel_digest(a)
    assert images.pixel_digest(a.reshape(320, 240, 3)) != images.pixel_digest(a)  # same bytes, other shape


def photo_set(folder, n: int = 6):
    folder.mkdir()
    for k in range(n):
        cv2.imwrite(str(folder / f"{k:02d}.jpg"), textured(10 + k))
    return folder


def test_a_photo_set_with_a_truncated_jpeg_is_refused_naming_it(tmp_path):
    folder = photo_set(tmp_path / "set")
    cut = folder / "03.jpg"
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 3])
    assert cv2.imread(str(cut)) is not None  # OpenCV alone decodes a part of it
    with pytest.raises(InvalidInputError, match=r"03\.jpg: the file is truncated or corrupt"):
        read_inputs(folder)
    with pytest.raises(InvalidInputError, match=r"03\.jpg: the file is truncated or corrupt"):
        read_inputs(str(folder / "*.jpg"))


def test_a_photo_set_holding_one_image_under_several_names_is_refused_naming_them(tmp_path):
    folder = photo_set(tmp_path / "set", 4)
    same = cv2.imread(str(folder / "01.jpg"))
    cv2.imwrite(str(folder / "01_copy.png"), same)  # lossless: the same decoded pixels
    (folder / "03_again.jpg").write_bytes((folder / "03.jpg").read_bytes())
    with pytest.raises(InvalidInputError, match=r"01\.jpg, 01_copy\.png; 03\.jpg, 03_again\.jpg hold the same image") as info:
        read_inputs(folder)
    assert info.value.argument == "input"
    with pytest.raises(InvalidInputError, match=r"00\.jpg, 00\.jpg hold the same image"):
        read_inputs([folder / "00.jpg", folder / "00.jpg", folder / "02.jpg"])
    for name in ("01_copy.png", "03_again.jpg"):
        (folder / name).unlink()
    assert len(read_inputs(folder).names) == 4


def sfm_cli(*args):
    return subprocess.run([sys.executable, "-m", "threeview.cli", "sfm", *map(str, args)], capture_output=True, text=True, timeout=120)


def test_sfm_cli_refuses_a_truncated_jpeg_and_a_repeated_image_at_once(tmp_path):
    """Exit status 2 with one line naming the file(s), like ``reconstruct``'s bad input, before
    any work."""
    folder = photo_set(tmp_path / "set")
    cut = folder / "05.jpg"
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 3])
    start = time.perf_counter()
    proc = sfm_cli(folder, "-o", tmp_path / "out")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "05.jpg: the file is truncated or corrupt" in proc.stderr
    cut.unlink()
    repeated = tmp_path / "repeated"
    repeated.mkdir()
    for name in "abcd":
        (repeated / f"{name}.jpg").write_bytes((folder / "00.jpg").read_bytes())
    proc = sfm_cli(repeated, "-o", tmp_path / "out")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "a.jpg, b.jpg, c.jpg, d.jpg hold the same image" in proc.stderr
    assert time.perf_counter() - start < 60


def test_sfm_cli_mask_is_read_by_the_one_reader(tmp_path):
    folder = photo_set(tmp_path / "set", 3)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.zeros((240, 320), np.uint8))
    proc = sfm_cli(folder, "-o", tmp_path / "out", "--mask", blank)
    assert proc.returncode == 2 and "invalid mask" in proc.stderr and "no pixel is marked usable" in proc.stderr, proc.stderr
    proc = sfm_cli(folder, "-o", tmp_path / "out", "--mask", tmp_path / "none.png")
    assert proc.returncode == 2 and "no such file" in proc.stderr, proc.stderr
