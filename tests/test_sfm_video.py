"""A video in ``threeview sfm``: streamed frame by frame into a folder (memory that does not
grow with its length, the same keyframes as the rule on the decoded frames held in a list), and
``--camera per-image`` on a video."""

from __future__ import annotations

import gc
import tempfile
import tracemalloc

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
pycolmap = pytest.importorskip("pycolmap")

from threeview.errors import InvalidInputError  # noqa: E402
from threeview.render import procedural_texture  # noqa: E402
from threeview.sfm import SfmOptions, read_inputs, sfm  # noqa: E402
from threeview.sfm.frames import nearest_keyframes  # noqa: E402
from threeview.sfm.inputs import frame_name, read_video, select_keyframes  # noqa: E402

from helpers import write_video  # noqa: E402

SIZE = (320, 240)


def _pan(path, n_frames, speed=3):
    """A camera panning across a flat texture, ``speed`` px a frame, back and forth (any length
    keeps moving and stays on the texture); MJPG."""
    texture = procedural_texture(np.random.default_rng(5), size=(SIZE[0] + 150, SIZE[1]))
    # x: a triangle wave over 0..150
    frames = (np.ascontiguousarray(texture[:, x:x + SIZE[0]]) for x in (abs((speed * k) % 300 - 150) for k in range(n_frames)))
    return write_video(path, frames, SIZE)


def _decoded(path):
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    return frames


def test_streamed_frames_are_on_disk_with_the_keyframes_of_the_rule_on_all_frames(tmp_path):
    path = _pan(tmp_path / "pan.avi", 40)
    decoded = _decoded(path)[::2]
    images = read_inputs(path, step=2, frames_dir=tmp_path / "frames")
    # The keyframe rule on the decoded frames held in a list (what reading the whole video did).
    keep = select_keyframes([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in decoded])
    assert images.frame_indices == [2 * n for n in keep] and len(keep) >= 3
    assert sorted(images.frame_indices + images.between) == list(range(0, 40, 2))
    assert images.images == [] and images.sizes == [SIZE] * len(keep) and images.folder == tmp_path / "frames"
    # Every frame after the step is written losslessly: the files are the decoded frames.
    for f in images.frame_indices + images.between:
        assert np.array_equal(cv2.imread(str(tmp_path / "frames" / frame_name(f))), decoded[f // 2]), f
    assert len(list((tmp_path / "frames").iterdir())) == len(decoded)


def test_without_a_folder_the_frames_live_as_long_as_the_set(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    images = read_inputs(_pan(tmp_path / "pan.avi", 12))
    folder = images.folder
    assert folder.parent == tmp_path / "tmp" and (folder / images.names[0]).is_file()
    del images
    gc.collect()
    assert not folder.exists()
    # A video rejected after its frames were written leaves none behind.
    with pytest.raises(InvalidInputError, match="no motion"):
        read_inputs(_pan(tmp_path / "still.avi", 12, speed=0))
    assert list((tmp_path / "tmp").iterdir()) == []


def _peak_bytes(path, folder):
    gc.collect()
    tracemalloc.start()
    try:
        read_video(path, folder=folder)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_reading_a_video_does_not_hold_its_frames(tmp_path):
    n = 15
    short, long = _pan(tmp_path / "short.avi", n), _pan(tmp_path / "long.avi", 4 * n)
    _peak_bytes(short, tmp_path / "warm-up")  # OpenCV's and numpy's first-call allocations
    peaks = [_peak_bytes(video, tmp_path / video.stem) for video in (short, long)]
    frame = SIZE[0] * SIZE[1] * 3
    # Holding the frames (BGR and grey, as the whole-video read did) would add 3n x 4/3 frames
    # for the 3n more; streaming adds a frame index and a name per frame, so the longer video's
    # peak stays within one frame of the shorter's. Also an absolute bound: the frames
    # held at once (the one read, its grey, the first, previous and last keyframe's grey
    # frames, the middle one read back, the tracker's arrays) are far fewer than the n frames.
    assert peaks[1] < peaks[0] + frame, peaks
    assert peaks[1] < n * frame / 2, peaks


def test_per_image_cameras_on_a_video_are_one_per_keyframe(tmp_path):
    from threeview.sfm.synthetic import walk

    images, cameras = walk(16, (256, 192), seed=2)
    path = tmp_path / "walk.avi"
    write_video(path, images, (256, 192), fps=5)
    result = sfm(path, tmp_path / "out", SfmOptions(camera="per-image", n_features=1500, max_size=None, verbose=False))
    keyframes = result.names
    assert 3 <= len(keyframes) < len(images)
    # One camera per keyframe (the view graph's images), each frame between keyframes in the
    # camera of its nearest keyframe, as the report and the model say.
    assert result.camera_of == list(range(len(keyframes)))
    assert [c.images for c in result.calibrations] == [[v] for v in range(len(keyframes))]
    assert [c["images"][0] for c in result.report["cameras"]] == keyframes
    frames = result.report["frames"]
    assert [e["frame"] for e in frames] == list(range(len(images))) and all(e["registered"] for e in frames)
    by = {im.name: im for im in result.model.images.values() if im.has_pose}
    key_frames = [e["frame"] for e in frames if e["keyframe"]]
    for e in frames:
        nearest = e["frame"] if e["keyframe"] else nearest_keyframes(e["frame"], key_frames)[0]
        assert by[e["name"]].camera_id == key_frames.index(nearest) + 1, e
    assert result.model.num_cameras() == len(keyframes)


def test_a_video_that_pauses_is_mapped(tmp_path):
    from threeview.sfm.synthetic import walk

    # The camera stops for three frames (a phone's repeated frames, an endoscope held still):
    # identical frames match with no motion at all, which determines no F; the pair is no edge,
    # and the run goes on (it stopped at the degenerate F).
    images, _ = walk(12, (256, 192), seed=2)
    path = tmp_path / "pause.avi"
    write_video(path, [*images[:6], images[6], images[6], *images[6:]], (256, 192), fps=5)
    result = sfm(path, tmp_path / "out", SfmOptions(n_features=1500, max_size=None, verbose=False))
    frames = result.report["frames"]
    assert len(frames) == len(images) + 2 and all(e["registered"] for e in frames)
    db = pycolmap.Database.open(str(tmp_path / "out" / "database.db"))
    try:
        id_of = {im.name: im.image_id for im in db.read_all_images()}
        assert not any(db.exists_two_view_geometry(id_of[frame_name(a)], id_of[frame_name(b)]) for a, b in ((6, 7), (6, 8), (7, 8)))
        assert db.exists_two_view_geometry(id_of[frame_name(5)], id_of[frame_name(6)])
    finally:
        db.close()
