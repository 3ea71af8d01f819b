"""A rendered zoom set with known cameras for ``sfm`` tests and benchmarks: the demo's room
corner (``threeview.render``) seen by many cameras, each with its own focal length, some
moving forward along the view direction and some fixating one point."""

from __future__ import annotations

import numpy as np

from ..render import corner_scene, render_noisy
from ..synthetic import TrueCamera, look_at
from ..views import image_centres


def zoom_set(n_views: int = 30, image_size: tuple[int, int] = (640, 480), *, focal_range=(0.6, 1.8), seed: int = 0,
             noise: float = 1.0):
    """(images, cameras): ``n_views`` views of the room corner, focal lengths uniform in
    ``focal_range`` x the larger image side. Every third camera fixates the corner's centre,
    every third one stands behind the previous one on its optical axis (forward motion), the
    others look at random points near the centre; the narrower the view, the farther back the
    camera, so that every view sees a similar part of the scene."""
    rng = np.random.default_rng(seed)
    planes = corner_scene(seed=seed, image_size=(64, 48)).planes
    w, h = image_size
    size = max(w, h)
    pp = image_centres([(w, h)])[0]
    fixation = np.array([-0.4, 0.0, 3.0])
    cameras = []
    for k in range(n_views):
        f = float(rng.uniform(*focal_range) * size)
        if k % 3 == 2 and cameras:
            prev = cameras[-1]
            axis = prev.R[2]
            centre = prev.centre + axis * rng.uniform(0.3, 0.6)  # forward along the previous view
            R = look_at(centre, centre + axis * 4.0, rng.uniform(-0.1, 0.1))
        else:
            distance = 4.2 + 1.5 * (f / size - 0.6)
            azimuth, elevation = rng.uniform(-0.35, 0.35), rng.uniform(-0.25, 0.05)
            direction = np.array([np.sin(azimuth) * np.cos(elevation), np.sin(elevation), -np.cos(azimuth) * np.cos(elevation)])
            centre = fixation + distance * direction
            target = fixation if k % 3 == 0 else fixation + rng.normal(scale=0.25, size=3)
            R = look_at(centre, target, rng.uniform(-0.1, 0.1))
        K = np.array([[f, 0, pp[0]], [0, f, pp[1]], [0, 0, 1.0]])
        cameras.append(TrueCamera(K, R, -R @ centre))
    return render_noisy(planes, cameras, image_size, noise, rng), cameras


def walk(n_frames: int = 10, image_size: tuple[int, int] = (320, 240), *, focal_factor: float = 0.9, seed: int = 0, noise: float = 1.0):
    """(images, cameras): a video-like walk through the room corner with one camera (focal
    length ``focal_factor`` x the larger image side), moving sideways and forward while
    panning across the corner."""
    rng = np.random.default_rng(seed)
    planes = corner_scene(seed=seed, image_size=(64, 48)).planes
    w, h = image_size
    f = focal_factor * max(w, h)
    cx, cy = image_centres([(w, h)])[0]
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
    cameras = []
    for s in np.linspace(0.0, 1.0, n_frames):
        centre = np.array([-0.9 + 1.4 * s, -0.4 + 0.2 * s, -2.4 + 0.9 * s])
        target = np.array([-0.9 + 0.8 * s, 0.1, 3.0])
        R = look_at(centre, target, 0.03 * np.sin(4 * s))
        cameras.append(TrueCamera(K, R, -R @ centre))
    return render_noisy(planes, cameras, image_size, noise, rng), cameras


def tube(n_frames: int = 12, image_size: tuple[int, int] = (320, 240), *, focal_factor: float = 0.7, step: float = 0.12,
         seed: int = 0, noise: float = 1.0, highlights: bool = True):
    """(images, cameras): an endoscope's view down a textured square tube (2 x 2 units, 8 long,
    closed at the far end) with one camera (focal length ``focal_factor`` x the larger image
    side) moving forward ``step`` a frame along its axis, swaying and turning with the distance
    travelled (at the default step, about a degree a frame). ``highlights``: two specular spots that move with the camera's own light, nearly
    fixed in the image (what matches between frames there is no scene point)."""
    import cv2

    from ..render import TexturedPlane, procedural_texture

    rng = np.random.default_rng(seed)
    length = 8.0
    wall = lambda origin, u, v, extent: TexturedPlane(np.array(origin, float), np.array(u, float), np.array(v, float),  # noqa: E731
                                                      extent, procedural_texture(rng, (512, 1024), blobs=1500))
    planes = (wall([-1, 1, 0], [1, 0, 0], [0, 0, 1], (2, length)), wall([-1, -1, 0], [1, 0, 0], [0, 0, 1], (2, length)),
              wall([-1, -1, 0], [0, 1, 0], [0, 0, 1], (2, length)), wall([1, -1, 0], [0, 1, 0], [0, 0, 1], (2, length)),
              TexturedPlane(np.array([-1.0, -1.0, length]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), (2, 2),
                            procedural_texture(rng, (512, 512))))
    w, h = image_size
    f = focal_factor * max(w, h)
    cx, cy = image_centres([(w, h)])[0]
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
    cameras = []
    for k in range(n_frames):
        s = step * k / 1.32
        centre = np.array([0.25 * np.sin(2.0 * s), 0.15 * np.sin(3.0 * s + 1.0), 0.6 + step * k])
        target = centre + np.array([0.3 * np.sin(2.5 * s + 0.5), 0.2 * np.cos(2.0 * s), 3.0])
        R = look_at(centre, target, 0.05 * np.sin(3 * s))
        cameras.append(TrueCamera(K, R, -R @ centre))
    images = render_noisy(planes, cameras, image_size, noise, rng)
    if highlights:
        ys, xs = np.mgrid[0:h, 0:w]
        for k, img in enumerate(images):
            glare = np.zeros((h, w), np.float32)
            for (ax, ay), r in (((0.38, 0.42), 0.035), ((0.64, 0.55), 0.025)):
                x0, y0 = (ax + 0.004 * np.sin(k)) * w, (ay + 0.004 * np.cos(k)) * h
                glare += 255 * np.exp(-((xs - x0) ** 2 + (ys - y0) ** 2) / (2 * (r * w) ** 2))
            images[k] = cv2.add(img, cv2.merge([glare] * 3).round().clip(0, 255).astype(np.uint8))
    return images, cameras
