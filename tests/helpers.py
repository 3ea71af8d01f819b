"""Shared helpers of the Python tests: observed data and error measures."""

from __future__ import annotations

import signal

import numpy as np

import threeview
from threeview.synthetic import Scene, random_scene, rotation_angle_deg
from threeview.views import PAIRS


def observe(scene: Scene, rng: np.random.Generator, sigma: float = 0.0):
    """F per pair with random sign and scale (8-point fit when noisy) and the pair's matches."""
    matches = [scene.matches(i, j, sigma, rng) for i, j in PAIRS]
    if sigma > 0:
        Fs = [threeview.fundamental_8point(a, b) for a, b in matches]
    else:
        Fs = [scene.fundamental(i, j) for i, j in PAIRS]
    Fs = [F * rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-3, 3) for F in Fs]
    return Fs, matches


def errors(res: threeview.ThreeViewResult, scene: Scene):
    """Largest relative focal error, rotation error (deg) and centre error (|C1| = 1)."""
    rots, centres, focals = scene.relative_truth()
    ef = max(abs(c.focal_length - f) / f for c, f in zip(res.cameras, focals))
    er = max(rotation_angle_deg(c.R, R) for c, R in zip(res.cameras, rots))
    et = max(np.linalg.norm(c.centre - C) for c, C in zip(res.cameras, centres))
    return ef, er, et


def solve(scene: Scene, Fs, matches, **kw):
    return threeview.decompose(*Fs, *matches, image_size=scene.image_size, **kw)


def scenes(seed: int, n: int, **kw):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield random_scene(rng, **kw), rng


def with_default_sigint() -> None:
    """``preexec_fn`` of a child that a test interrupts: a shell starts background jobs with
    SIGINT ignored, a child inherits that, and Python then installs no KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def write_video(path, frames, size, fps: float = 10):
    """``frames`` (BGR images of ``size`` (w, h), any iterable) as an MJPG video at ``path``."""
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


def small_reconstruction():
    """A pipeline.Reconstruction of a synthetic scene (no images), enough to write outputs."""
    from threeview import pipeline, points

    rng = np.random.default_rng(3)
    scene = random_scene(rng, n_points=60)
    Fs, matches = observe(scene, rng)
    res = solve(scene, Fs, matches)
    kp = [scene.project(v) for v in range(3)]
    ids = np.c_[np.arange(60), np.arange(60)]
    cloud = points.reconstruct_points(res, kp, [ids] * 3)
    reports = [pipeline.PairReport(p, 60, 60, 0.0, F, ids, "") for p, F in zip(PAIRS, Fs)]
    feats = [pipeline.Features(k, np.zeros((60, 128), np.float32)) for k in kp]
    return pipeline.Reconstruction([scene.image_size] * 3, reports, res, cloud, feats)


def colmap_database(tmp_path, names, images, camera_model: str, camera_mode):
    """``images`` written as ``tmp_path/images/names``, then a database of them as COLMAP makes
    it: features with ``camera_model`` cameras (``camera_mode``), every pair matched."""
    import cv2
    import pycolmap

    folder = tmp_path / "images"
    folder.mkdir()
    for name, img in zip(names, images):
        cv2.imwrite(str(folder / name), img)
    db = tmp_path / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = camera_model
    pycolmap.extract_features(db, folder, image_names=names, camera_mode=camera_mode, reader_options=reader, device=pycolmap.Device.cpu)
    pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
    return db
