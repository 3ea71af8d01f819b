"""Rendered image sets with known cameras for ``sfm`` tests and benchmarks: a zoom set (the
demo's room corner seen by many cameras, each with its own focal length, some moving forward
along the view direction and some fixating one point), an endoscope's tube, and a walk of any
length around a courtyard with revisits (``courtyard_walk``, for large sets and retrieval)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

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


#: The courtyard walk's progress per view (world units along a straight; the walls stand
#: WALL_DISTANCE away): neighbours share most of their view, as in a photo walk.
WALK_STEP = 0.25
WALL_DISTANCE = 2.5
#: The walk's corners are quarter circles of CORNER_RADIUS, and a walker turning a corner takes
#: more pictures: each radian of turn counts as TURN_COST units of progress besides its arc.
#: (With sharp corners, or corners walked at the straights' pace with a long lens, the views
#: before and after one share nothing and the walk falls apart in pieces.)
CORNER_RADIUS = 1.0
TURN_COST = 2.5
#: The smallest loop (progress units): a small set walks a courtyard with corners of full
#: radius and straights between them, in longer steps.
MIN_LOOP = 32.0
#: The fewest views of a whole walk (about 0.37 units a step on the smallest loop).
FULL_WALK_VIEWS = 100
#: The share of the loop walked a second time, closer to the centre: the revisits.
REVISIT = 0.15


@dataclass(frozen=True)
class Courtyard:
    """A walk around the inside of a rectangular courtyard (walls of facade segments set back
    at random, the ground in front of them), looking out at the walls, ahead and down; its size
    grows with the number of views, so that views per unit of wall do not."""

    planes: tuple
    cameras: list
    image_size: tuple[int, int]
    #: Each view's progress along the loop (its second pass beyond ``loop``).
    progress: np.ndarray
    loop: float


def courtyard_walk(n_views: int, image_size: tuple[int, int] = (640, 480), *, focal_range=(0.7, 1.4), seed: int = 0) -> Courtyard:
    """``n_views`` cameras (focal lengths uniform in ``focal_range`` x the image width, one
    each) walking ``1 + REVISIT`` times around a courtyard whose loop is
    ``n_views WALK_STEP / (1 + REVISIT)`` units of progress (at least ``MIN_LOOP``): the last
    ``REVISIT`` of the views see again what the first ones saw, from 0.6 units further in and
    0.3 higher. Fewer than ``FULL_WALK_VIEWS`` views are the first ones of that many: a walk
    of fewer views around the whole courtyard would step too far for its views to overlap.
    Not rendered: see ``render_views``."""
    from ..render import TexturedPlane, procedural_texture

    rng = np.random.default_rng(seed)
    walk_views = max(n_views, FULL_WALK_VIEWS)
    loop = max(walk_views * WALK_STEP / (1 + REVISIT), MIN_LOOP)
    # The path: [-a/2, a/2] x [-b/2, b/2] in (x, z), a = 2 b, its corners rounded; its progress
    # 2 (a + b) - 8 r + 2 pi (r + TURN_COST). y is down, the eyes at y = 0.
    r = CORNER_RADIUS
    b = (loop + 8 * r - 2 * np.pi * (r + TURN_COST)) / 6
    a = 2 * b
    segment, height, ground = 3.0, 4.0, 1.6
    planes = []
    for k in range(4):  # walls counter-clockwise, each facing the courtyard's centre
        corner = np.array([(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)][k], float)
        along = np.array([(1, 0, 0), (0, 0, 1), (-1, 0, 0), (0, 0, -1)][k], float)
        outward = np.array([(0, 0, -1), (1, 0, 0), (0, 0, 1), (-1, 0, 0)][k], float)
        half = np.array([a / 2 + WALL_DISTANCE, 0, b / 2 + WALL_DISTANCE])
        start = corner * half
        length = float(np.abs(along) @ (2 * half))
        n_seg = max(1, int(round(length / segment)))
        for s in range(n_seg):
            seg = length / n_seg
            setback = outward * rng.uniform(0.0, 0.6)
            origin = start + along * seg * s + setback + np.array([0, ground - height, 0])
            planes.append(TexturedPlane(origin, along, np.array([0, 1.0, 0]), (seg, height),
                                        procedural_texture(rng, (384, 512), blobs=500)))
            # The ground strip in front of the segment, out to the path.
            inward = -outward * (WALL_DISTANCE + 0.5)
            planes.append(TexturedPlane(start + along * seg * s + np.array([0, ground, 0]) + inward, along, -inward / np.linalg.norm(inward),
                                        (seg, WALL_DISTANCE + 0.5), procedural_texture(rng, (384, 384), blobs=400)))
    w, h = image_size
    pp = image_centres([(w, h)])[0]
    progress = np.arange(n_views) * loop * (1 + REVISIT) / walk_views
    cameras = []
    for u in progress:
        second = u >= loop
        centre, heading, outward = _loop_point(u % loop, a, b, r)
        centre = centre - outward * (0.6 if second else 0.0) + np.array([0, -0.3 if second else 0.0, 0]) + rng.normal(scale=0.03, size=3)
        yaw = np.radians(rng.uniform(45, 55))
        look = np.cos(yaw) * heading + np.sin(yaw) * outward + np.array([0, np.tan(np.radians(rng.uniform(10, 20))), 0])
        R = look_at(centre, centre + look, rng.uniform(-0.05, 0.05))
        f = float(rng.uniform(*focal_range) * w)
        cameras.append(TrueCamera(np.array([[f, 0, pp[0]], [0, f, pp[1]], [0, 0, 1.0]]), R, -R @ centre))
    return Courtyard(tuple(planes), cameras, (w, h), progress, loop)


def _loop_point(u: float, a: float, b: float, r: float):
    """(position, unit heading, unit outward normal) at progress ``u`` along the rectangle
    [-a/2, a/2] x [-b/2, b/2] (x, z) with corners rounded to radius ``r``, counter-clockwise
    from (-a/2 + r, -b/2) along +x; a corner's radian of turn takes ``r + TURN_COST`` units."""
    sides = ((np.array([-a / 2 + r, 0, -b / 2]), np.array([1.0, 0, 0]), np.array([0, 0, -1.0]), a - 2 * r),
             (np.array([a / 2, 0, -b / 2 + r]), np.array([0, 0, 1.0]), np.array([1.0, 0, 0]), b - 2 * r),
             (np.array([a / 2 - r, 0, b / 2]), np.array([-1.0, 0, 0]), np.array([0, 0, 1.0]), a - 2 * r),
             (np.array([-a / 2, 0, b / 2 - r]), np.array([0, 0, -1.0]), np.array([-1.0, 0, 0]), b - 2 * r))
    per_radian = r + TURN_COST
    for start, heading, outward, length in sides:
        if u <= length:
            return start + heading * u, heading, outward
        u -= length
        if u <= per_radian * np.pi / 2:  # the corner: a quarter circle about a centre r inward of the side's end
            phi = u / per_radian
            centre = start + heading * length - outward * r
            return (centre + r * (np.cos(phi) * outward + np.sin(phi) * heading), np.cos(phi) * heading - np.sin(phi) * outward,
                    np.cos(phi) * outward + np.sin(phi) * heading)
        u -= per_radian * np.pi / 2
    start, heading, outward, _ = sides[0]
    return start, heading, outward


def render_views(world: Courtyard, folder, *, noise: float = 1.0, seed: int = 0, quality: int = 95) -> list:
    """Each view of ``world`` rendered into ``folder`` as a JPEG (``view_00000.jpg``...), one
    at a time, so that a thousand views need one image's memory; the files, in view order."""
    import cv2

    from ..render import render

    rng = np.random.default_rng(seed)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for k, camera in enumerate(world.cameras):
        img = render(world.planes, camera, world.image_size).astype(np.float32)
        img += rng.normal(scale=noise, size=img.shape)
        files.append(folder / f"view_{k:05d}.jpg")
        cv2.imwrite(str(files[-1]), img.round().clip(0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return files


#: Spacing of the scene points that ``true_overlaps`` projects (world units).
OVERLAP_SPACING = 0.1


def true_overlaps(world: Courtyard, min_share: float = 0.2) -> set[tuple[int, int]]:
    """The pairs (i < j) of views that truly overlap: each sees at least ``min_share`` of the
    scene points (a grid ``OVERLAP_SPACING`` apart on every plane) that the other sees. A point
    is seen when it is in front and inside the image; occlusion is not modelled (the walls face
    the centre and the walk looks out at them, so little hides)."""
    pts = []
    for plane in world.planes:
        u = np.arange(OVERLAP_SPACING / 2, plane.extent[0], OVERLAP_SPACING)
        v = np.arange(OVERLAP_SPACING / 2, plane.extent[1], OVERLAP_SPACING)
        uu, vv = np.meshgrid(u, v)
        p = plane.origin + uu.reshape(-1, 1) * plane.axis_u + vv.reshape(-1, 1) * plane.axis_v
        pts.append(p)
    pts = np.vstack(pts)
    w, h = world.image_size
    seen = []
    for cam in world.cameras:
        x = pts @ cam.R.T + cam.t
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (x @ cam.K.T)[:, :2] / x[:, 2:]
        ok = (x[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        seen.append(set(np.flatnonzero(ok).tolist()))
    pairs = set()
    for i in range(len(seen)):
        for j in range(i + 1, len(seen)):
            common = len(seen[i] & seen[j])
            if seen[i] and seen[j] and common >= min_share * max(len(seen[i]), len(seen[j])):
                pairs.add((i, j))
    return pairs


def zoom_focal(n_frames: int, focal=(700.0, 1400.0, 900.0)) -> np.ndarray:
    """A zoom lens's focal length per frame (pixels): it holds ``focal[0]`` for the first eighth
    of the frames, zooms in to ``focal[1]`` over the next quarter, holds it for a quarter, zooms
    out to ``focal[2]`` over a fifth and holds that to the end. Each ramp is a half cosine in
    log focal length (a zoom motor speeds up and slows down): smooth, and still a ramp that a
    constant does not fit."""
    t = np.arange(n_frames) / max(n_frames - 1, 1)
    log_f = np.full(n_frames, np.log(focal[0]))
    for (a, b), (f0, f1) in (((0.125, 0.375), focal[:2]), ((0.625, 0.825), focal[1:])):
        s = np.clip((t - a) / (b - a), 0.0, 1.0)
        inside = t >= a
        log_f[inside] = np.log(f0) + (np.log(f1) - np.log(f0)) * 0.5 * (1 - np.cos(np.pi * s[inside]))
    return np.exp(log_f)


def zoom_room(seed: int = 0, texture_px: int = 2048):
    """The planes of a textured room (6 wide, 4 high, 16 deep: floor, ceiling, three walls) with
    five textured panels standing in its far half at unlike depths and angles, so that a narrow
    view down the room still sees depth (a far wall alone is a plane, which determines no F)."""
    from ..render import TexturedPlane, procedural_texture

    rng = np.random.default_rng(seed)

    def plane(origin, u, v, extent, px):
        aspect = extent[1] / extent[0]
        return TexturedPlane(np.array(origin, float), np.array(u, float), np.array(v, float), extent,
                             procedural_texture(rng, (px, max(256, int(px * aspect))), blobs=int(2500 * px / 2048 * max(1.0, aspect))))

    half = texture_px // 2
    room = [plane([-3, -2, 16], [1, 0, 0], [0, 1, 0], (6, 4), texture_px),  # far wall
            plane([-3, -2, -1], [0, 0, 1], [0, 1, 0], (17, 4), texture_px),  # left wall
            plane([3, -2, -1], [0, 0, 1], [0, 1, 0], (17, 4), texture_px),  # right wall
            plane([-3, 2, -1], [1, 0, 0], [0, 0, 1], (6, 17), half),  # floor (y down)
            plane([-3, -2, -1], [1, 0, 0], [0, 0, 1], (6, 17), half)]  # ceiling
    panels = []
    for x, z, yaw, width in ((-1.6, 8.5, 0.5, 1.6), (1.2, 10.0, -0.4, 1.8), (-0.2, 12.5, 0.2, 2.0), (2.0, 13.5, -0.8, 1.2),
                             (-2.1, 14.2, 0.9, 1.4)):
        u = np.array([np.cos(yaw), 0.0, np.sin(yaw)])
        panels.append(plane(np.array([x, -0.6, z]) - 0.5 * width * u, u, [0, 1, 0], (width, 2.6), half))
    return tuple(room + panels)


def zoom_video_cameras(n_frames: int = 320, image_size: tuple[int, int] = (800, 600), focal=(700.0, 1400.0, 900.0)):
    """The true cameras of ``zoom_video``: walking 5 units down the room while swaying sideways
    and panning (about +-14 deg yaw, +-5 deg pitch, slow), the focal length ``zoom_focal``."""
    w, h = image_size
    cx, cy = image_centres([(w, h)])[0]
    cameras = []
    for k, f in enumerate(zoom_focal(n_frames, focal)):
        s = 2 * np.pi * k / n_frames
        centre = np.array([0.8 * np.sin(1.5 * s), 0.25 * np.sin(2.5 * s + 0.3), 5.0 * k / n_frames])
        yaw, pitch = 0.25 * np.sin(2.0 * s + 0.7), 0.09 * np.sin(3.0 * s)
        target = centre + np.array([np.sin(yaw), np.sin(pitch), np.cos(yaw)])
        R = look_at(centre, target, 0.03 * np.sin(2.0 * s))
        K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
        cameras.append(TrueCamera(K, R, -R @ centre))
    return cameras


def zoom_video(n_frames: int = 320, image_size: tuple[int, int] = (800, 600), *, focal=(700.0, 1400.0, 900.0), seed: int = 0,
               noise: float = 1.0, texture_px: int = 2048):
    """(frames, cameras), frames generated one at a time (a video need not be held): a camera
    walking through ``zoom_room`` while it zooms (``zoom_focal``: ``focal[0]`` -> ``focal[1]``,
    hold, -> ``focal[2]``). ``focal=(f, f, f)``: a fixed-focal video of the same walk."""
    from ..render import render

    planes = zoom_room(seed, texture_px)
    cameras = zoom_video_cameras(n_frames, image_size, focal)
    rng = np.random.default_rng(seed + 1)

    def frames():
        for cam in cameras:
            img = render(planes, cam, image_size).astype(np.float32) + rng.normal(scale=noise, size=(image_size[1], image_size[0], 3))
            yield img.round().clip(0, 255).astype(np.uint8)

    return frames(), cameras


def write_video(frames, path) -> Path:
    """``frames`` (BGR uint8) as a lossless video: FFV1 in an AVI where OpenCV's FFmpeg writes
    it (checked by reading the first frame back), else PNG files in the folder ``path`` without
    its suffix, which ``sfm`` reads as a sequence. Returns the video or the folder."""
    import cv2

    path = Path(path)
    frames = iter(frames)
    first = next(frames)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 25, (first.shape[1], first.shape[0]))
    if writer.isOpened():
        writer.write(first)
        for img in frames:
            writer.write(img)
        writer.release()
        cap = cv2.VideoCapture(str(path))
        ok, back = cap.read()
        cap.release()
        if ok and np.array_equal(back, first):
            return path
        raise OSError(f"{path}: OpenCV's FFV1 video does not read back losslessly")
    folder = path.with_suffix("")
    folder.mkdir(parents=True, exist_ok=True)
    for k, img in enumerate([first, *frames]):
        cv2.imwrite(str(folder / f"frame{k:06d}.png"), img)
    return folder
