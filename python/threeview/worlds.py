"""Seeded random test worlds for the self-calibration, at the level of matches (numpy only).

A world is N cameras (each with its own focal length, 0.4-3 x the image width) along a path
(orbit, forward walk, fixation of one point, pure-rotation stretches, near-collinear centres,
or a mix of these) looking at a scene (a plane with some relief, a room corner, a street of
two facades, an object cloud). Each image's keypoints are the projections of the scene points
it sees (in front of the camera and inside the image, detected with some probability) with
Gaussian pixel noise, plus clutter keypoints; each pair's matches are index pairs into the two
images' keypoint arrays: the true correspondences (a point detected in both and matched) and a
share of outlier matches between random keypoints. One noisy position per keypoint is shared by
all pairs, so three-view tracks exist as in real data.

Conventions as in ``threeview.synthetic``: ``cam_from_world`` poses (``X_cam = R X + t``),
OpenCV pixels, the principal point at ``((w-1)/2, (h-1)/2)``, ``x_j^T F_ij x_i = 0``.

``identifiability`` says from the truth whether a camera's focal length is determined by a
triplet's matches at the world's noise level (the Cramer-Rao bound of the three pairs'
epipolar geometry); see its docstring and ``docs/verdict_random.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations

import numpy as np

from .synthetic import TrueCamera, look_at, skew
from .views import image_centres

SCENE_KINDS = ("plane", "corner", "street", "object")
PATH_KINDS = ("orbit", "forward", "fixation", "rotation", "collinear", "mixed")
IMAGE_SIZES = ((640, 480), (800, 600), (1024, 768), (1280, 720), (1600, 1200), (1920, 1080), (2048, 1536), (3072, 2048))
#: Focal lengths, multiples of the image width.
FOCAL_RANGE = (0.4, 3.0)
NOISE_RANGE = (0.3, 2.0)  # pixels, Gaussian per coordinate
OUTLIER_RANGE = (0.0, 0.3)  # share of a pair's matches that are wrong
#: A camera is identifiable in a triplet when the Cramer-Rao standard deviation of its log focal
#: length is below this: a correct (efficient) solver is then within 2 % at two sigma.
IDENTIFIABLE_STD = 0.01
#: A camera is determinable when that bound is below this: a correct solver is then within 2 %
#: at four sigma (6e-5 of noise draws, 0.3 of 5,000 cameras). The verdict's coverage is judged
#: on these: at ``IDENTIFIABLE_STD`` an efficient solver is more than 2 % off in 4.6 % of the
#: draws, so "none wrong" and "every identifiable camera covered" would contradict each other.
DETERMINABLE_STD = 0.005
#: A pair whose translation direction the matches determine only to worse than this (radians,
#: Cramer-Rao) has no usable epipolar geometry (pure rotation): it is left out of the bound.
PAIR_DIRECTION_STD = 0.05


@dataclass
class World:
    seed: int
    scene: str
    path: str
    image_size: tuple[int, int]  # (w, h), every image
    noise_px: float
    outlier_share: float
    focal_mode: str  # "random", "equal" or "stretches"
    cameras: list[TrueCamera]
    points: np.ndarray  # (P, 3) world
    #: Per image: (K_v, 2) pixel keypoints and (K_v,) the scene point of each (-1: clutter).
    keypoints: list[np.ndarray]
    point_ids: list[np.ndarray]
    #: (i, j) with i < j -> (M, 2) keypoint index pairs (every match, outliers included).
    matches: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    #: (i, j) -> (M,) bool: the match is a true correspondence.
    true_match: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)

    @property
    def n_cameras(self) -> int:
        return len(self.cameras)

    @property
    def focal_lengths(self) -> np.ndarray:
        return np.array([c.focal_length for c in self.cameras])

    @property
    def principal_point(self) -> np.ndarray:
        return image_centres([self.image_size])[0]

    def project(self, v: int, X: np.ndarray | None = None) -> np.ndarray:
        return project(self.cameras[v], self.points if X is None else X)

    def fundamental(self, i: int, j: int) -> np.ndarray:
        """Exact ``F_ij`` (``x_j^T F_ij x_i = 0``, unit Frobenius norm)."""
        return fundamental(self.cameras[i], self.cameras[j])

    def pair(self, i: int, j: int, *, noisy: bool = True, inliers_only: bool = False):
        """(points_i, points_j) of the pair's matches: the keypoints (``noisy``) or the exact
        projections of the true matches' points (then only the true matches)."""
        m = self.matches[(i, j)]
        if not noisy or inliers_only:
            m = m[self.true_match[(i, j)]]
        if noisy:
            return self.keypoints[i][m[:, 0]], self.keypoints[j][m[:, 1]]
        pid = self.point_ids[i][m[:, 0]]
        return self.project(i, self.points[pid]), self.project(j, self.points[pid])

    def describe(self) -> str:
        w, h = self.image_size
        f = ", ".join(f"{x / w:.2f}" for x in self.focal_lengths)
        return (f"seed {self.seed}: {self.scene} / {self.path}, {self.n_cameras} cameras {w}x{h}, noise {self.noise_px:.2f} px, "
                f"outliers {100 * self.outlier_share:.0f} %, focal ({self.focal_mode}) x width: {f}")


def project(cam: TrueCamera, X: np.ndarray) -> np.ndarray:
    p = (cam.K @ (cam.R @ X.T + cam.t[:, None])).T
    return p[:, :2] / p[:, 2:3]


def fundamental(a: TrueCamera, b: TrueCamera) -> np.ndarray:
    R = b.R @ a.R.T
    t = b.t - R @ a.t
    F = np.linalg.inv(b.K).T @ skew(t) @ R @ np.linalg.inv(a.K)
    return F / np.linalg.norm(F)


def camera(f: float, image_size, centre, R) -> TrueCamera:
    cx, cy = image_centres([image_size])[0]
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    R = np.asarray(R, float)
    return TrueCamera(K, R, -R @ np.asarray(centre, float))


def _rotation(axis_angle) -> np.ndarray:
    v = np.asarray(axis_angle, float)
    a = np.linalg.norm(v)
    if a < 1e-15:
        return np.eye(3) + skew(v)
    k = skew(v / a)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


# ---- scenes: points around the origin, size ~1, the cameras stand at -z looking along +z ----

def scene_points(kind: str, rng: np.random.Generator, n: int) -> np.ndarray:
    if kind == "plane":  # a wall facing the cameras, with relief up to 0-15 % of its size
        relief = rng.uniform(0.0, 0.15)
        xy = rng.uniform(-1.5, 1.5, size=(n, 2))
        z = relief * (np.sin(2.1 * xy[:, 0]) * np.cos(1.7 * xy[:, 1]) + rng.uniform(-0.5, 0.5, n))
        return np.column_stack([xy, z])
    if kind == "corner":  # box interior: a back wall, a side wall and the floor (y down)
        k = rng.integers(0, 3, n)
        u, v = rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n)
        X = np.column_stack([u, v, np.full(n, 1.0)])  # back wall z = 1
        side = k == 1
        X[side] = np.column_stack([np.full(side.sum(), -1.0), v[side], u[side]])  # wall x = -1
        floor = k == 2
        X[floor] = np.column_stack([u[floor], np.full(floor.sum(), 1.0), v[floor]])  # floor y = 1
        return X
    if kind == "street":  # two facades x = +-1 along z in [-1, 8], and some ground
        k = rng.random(n)
        z = rng.uniform(-1.0, 8.0, n)
        y = rng.uniform(-1.5, 1.0, n)
        x = np.where(k < 0.45, -1.0, 1.0) + rng.normal(scale=0.02, size=n)
        ground = k > 0.9
        x[ground], y[ground] = rng.uniform(-1.0, 1.0, ground.sum()), 1.0
        return np.column_stack([x, y, z])
    if kind == "object":  # a cloud: blobs in a ball of radius ~1
        centres = rng.normal(scale=0.5, size=(rng.integers(1, 6), 3))
        X = centres[rng.integers(0, len(centres), n)] + rng.normal(scale=rng.uniform(0.2, 0.5), size=(n, 3))
        return X / max(1.0, np.percentile(np.linalg.norm(X, axis=1), 90))
    raise ValueError(f"unknown scene kind {kind!r}")


# ---- focal lengths ----

def focal_factors(rng: np.random.Generator, n: int) -> tuple[str, np.ndarray]:
    lo, hi = np.log(FOCAL_RANGE[0]), np.log(FOCAL_RANGE[1])
    mode = str(rng.choice(["random", "equal", "stretches"], p=[0.5, 0.25, 0.25]))
    if mode == "random":
        return mode, np.exp(rng.uniform(lo, hi, n))
    if mode == "equal":
        return mode, np.full(n, np.exp(rng.uniform(lo, hi)))
    out, k = np.empty(n), 0
    while k < n:  # stretches of 2-4 equal focal lengths, each a zoom change
        m = int(rng.integers(2, 5))
        out[k:k + m] = np.exp(rng.uniform(lo, hi))
        k += m
    return mode, out


# ---- paths ----

def _distance(factor: float, rng) -> float:
    """Distance at which the scene (size ~1) fills a view of focal length factor x width."""
    return 2.0 * factor * rng.uniform(0.9, 1.4) + 0.6


def _orbit_centre(distance: float, azimuth: float, elevation: float) -> np.ndarray:
    return distance * np.array([np.sin(azimuth) * np.cos(elevation), np.sin(elevation), -np.cos(azimuth) * np.cos(elevation)])


def path_cameras(kind: str, scene: str, rng: np.random.Generator, factors: np.ndarray, image_size) -> list[TrueCamera]:
    w = image_size[0]
    n = len(factors)
    fixed_distance = rng.random() < 0.3  # zooming in place rather than stepping back with the lens
    dist = [(_distance(float(np.median(factors)), rng) if fixed_distance else _distance(f, rng)) for f in factors]
    if scene == "street":  # inside the street, looking along it
        dist = [min(d, 3.0) for d in dist]
    roll = lambda: rng.uniform(-0.15, 0.15)  # noqa: E731
    cams = []
    span = rng.uniform(0.3, 1.4)  # azimuth range of an orbit, radians
    elev = rng.uniform(-0.3, 0.1)
    if kind == "orbit":
        az = np.sort(rng.uniform(-span / 2, span / 2, n))
        for f, d, a in zip(factors, dist, az):
            c = _orbit_centre(d, a, elev + rng.uniform(-0.15, 0.15))
            target = rng.normal(scale=rng.uniform(0.1, 0.4), size=3)
            cams.append(camera(f * w, image_size, c, look_at(c, target, roll())))
    elif kind == "forward":  # along the optical axis, small wobble
        d0 = max(dist)
        axis = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1), 1.0])
        axis /= np.linalg.norm(axis)
        steps = np.cumsum(rng.uniform(0.03, 0.12, n)) * d0
        wobble = rng.uniform(0.0, 0.05)
        for f, s in zip(factors, steps - steps[0]):
            c = -d0 * axis + s * axis + rng.normal(scale=0.01 * d0, size=3)
            R = _rotation(rng.normal(scale=wobble, size=3)) @ look_at(c, c + axis, roll())
            cams.append(camera(f * w, image_size, c, R))
    elif kind == "fixation":  # every axis through one point
        fix = rng.normal(scale=0.2, size=3)
        az = np.sort(rng.uniform(-span / 2, span / 2, n))
        for f, d, a in zip(factors, dist, az):
            c = fix + _orbit_centre(d, a, elev + rng.uniform(-0.15, 0.15))
            cams.append(camera(f * w, image_size, c, look_at(c, fix, roll())))
    elif kind == "rotation":  # stations on an orbit, at each a pure rotation (pan/tilt) stretch
        k = 0
        while k < n:
            m = min(int(rng.integers(2, 5)), n - k)
            c0 = _orbit_centre(dist[k], rng.uniform(-span / 2, span / 2), elev)
            for q in range(m):
                c = c0 + rng.normal(scale=1e-4 * dist[k], size=3)
                target = rng.normal(scale=0.5, size=3)
                cams.append(camera(factors[k + q] * w, image_size, c, look_at(c, target, roll())))
            k += m
    elif kind == "collinear":  # centres near a line (sideways or oblique), the aims varied
        d0 = float(np.median(dist))
        direction = np.array([1.0, rng.uniform(-0.2, 0.2), rng.uniform(-0.7, 0.7)])
        direction /= np.linalg.norm(direction)
        s = np.sort(rng.uniform(-0.4, 0.4, n)) * d0
        off = rng.uniform(0.0, 0.02)
        for f, si in zip(factors, s):
            c = np.array([0.0, 0.0, -d0]) + si * direction + rng.normal(scale=off * d0, size=3)
            target = rng.normal(scale=rng.uniform(0.05, 0.5), size=3)
            cams.append(camera(f * w, image_size, c, look_at(c, target, roll())))
    elif kind == "mixed":  # the zoom set's path: orbit views, every third fixating, forward steps
        fix = rng.normal(scale=0.2, size=3)
        for k, (f, d) in enumerate(zip(factors, dist)):
            if k % 3 == 2 and cams:
                prev = cams[-1]
                axis = prev.R[2]
                c = prev.centre + axis * rng.uniform(0.1, 0.25) * d
                cams.append(camera(f * w, image_size, c, look_at(c, c + axis, roll() / 2)))
            else:
                c = fix + _orbit_centre(d, rng.uniform(-span / 2, span / 2), elev + rng.uniform(-0.15, 0.15))
                target = fix if k % 3 == 0 else fix + rng.normal(scale=0.25, size=3)
                cams.append(camera(f * w, image_size, c, look_at(c, target, roll())))
    else:
        raise ValueError(f"unknown path kind {kind!r}")
    if scene == "street":  # the street's cameras stand between the facades
        cams = [camera(c.focal_length, image_size, c.centre * np.array([0.35, 0.5, 1.0]), c.R) for c in cams]
    return cams


# ---- the world ----

def make_world(seed: int, *, n_cameras: int | None = None, scene: str | None = None, path: str | None = None,
               image_size=None, noise_px: float | None = None, outlier_share: float | None = None, n_points: int | None = None,
               factors=None) -> World:
    """The world of ``seed`` (every choice drawn from it unless given)."""
    rng = np.random.default_rng([seed, 29])
    n = int(rng.integers(6, 13)) if n_cameras is None else int(n_cameras)
    scene = str(rng.choice(SCENE_KINDS)) if scene is None else scene
    path = str(rng.choice(PATH_KINDS)) if path is None else path
    size = tuple(IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))]) if image_size is None else tuple(image_size)
    noise = float(np.exp(rng.uniform(*np.log(NOISE_RANGE)))) if noise_px is None else float(noise_px)
    outliers = float(rng.uniform(*OUTLIER_RANGE)) if outlier_share is None else float(outlier_share)
    n_points = int(rng.integers(400, 1500)) if n_points is None else int(n_points)
    mode, fac = focal_factors(rng, n)
    if factors is not None:
        mode, fac = "given", np.broadcast_to(np.asarray(factors, float), (n,)).copy()
    X = scene_points(scene, rng, n_points)
    cams = path_cameras(path, scene, rng, fac, size)
    world = World(seed, scene, path, size, noise, outliers, mode, cams, X, [], [])
    _observe(world, rng)
    return world


def world_from_cameras(cameras, points, image_size, *, noise_px: float = 1.0, outlier_share: float = 0.0, seed: int = 0,
                       scene: str = "given", path: str = "given") -> World:
    """A world of given cameras and scene points (hand-made cases), observed as ``make_world``
    observes its own."""
    rng = np.random.default_rng([seed, 30])
    world = World(seed, scene, path, tuple(image_size), float(noise_px), float(outlier_share), "given", list(cameras),
                  np.asarray(points, float), [], [])
    _observe(world, rng)
    return world


def _observe(world: World, rng: np.random.Generator) -> None:
    """Keypoints (detections of visible points, noisy, and clutter) and each pair's matches."""
    w, h = world.image_size
    detect = rng.uniform(0.6, 0.95)  # probability that a visible point is detected in an image
    seen = []
    for v, cam in enumerate(world.cameras):
        depth = (cam.R @ world.points.T + cam.t[:, None])[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = project(cam, world.points)
        inside = (depth > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        ids = np.flatnonzero(inside & (rng.random(len(depth)) < detect))
        n_clutter = int(rng.integers(0, max(1, len(ids) // 4) + 1))
        kp = np.vstack([uv[ids] + rng.normal(scale=world.noise_px, size=(len(ids), 2)),
                        np.column_stack([rng.uniform(0, w - 1, n_clutter), rng.uniform(0, h - 1, n_clutter)])])
        pid = np.concatenate([ids, np.full(n_clutter, -1)])
        order = rng.permutation(len(pid))  # keypoints in no particular order
        world.keypoints.append(np.ascontiguousarray(kp[order]))
        world.point_ids.append(pid[order])
        seen.append({int(p): k for k, p in enumerate(pid[order]) if p >= 0})
    for i, j in combinations(range(world.n_cameras), 2):
        common = sorted(set(seen[i]) & set(seen[j]))
        common = [p for p in common if rng.random() < 0.9]  # the matcher misses some
        true = np.array([[seen[i][p], seen[j][p]] for p in common], dtype=np.int64).reshape(-1, 2)
        n_out = int(round(world.outlier_share / (1 - world.outlier_share) * len(true)))
        ki, kj = len(world.keypoints[i]), len(world.keypoints[j])
        wrong = np.column_stack([rng.integers(0, ki, n_out), rng.integers(0, kj, n_out)]) if ki and kj else np.zeros((0, 2), np.int64)
        m = np.vstack([true, wrong]).astype(np.int64)
        is_true = np.concatenate([np.ones(len(true), bool), np.zeros(len(wrong), bool)])
        # a "wrong" match that happens to pair one point's two detections is a true one
        if len(wrong):
            pi, pj = world.point_ids[i][wrong[:, 0]], world.point_ids[j][wrong[:, 1]]
            is_true[len(true):] = (pi >= 0) & (pi == pj)
        order = rng.permutation(len(m))
        world.matches[(i, j)], world.true_match[(i, j)] = m[order], is_true[order]


# ---- identifiability from the truth ----

def sampson_distances(F: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed Sampson distances (pixels) of matches a (image i) -> b (image j), ``b^T F a = 0``."""
    ah = np.column_stack([a, np.ones(len(a))])
    bh = np.column_stack([b, np.ones(len(b))])
    Fa = ah @ F.T
    Ftb = bh @ F
    e = np.einsum("ij,ij->i", bh, Fa)
    return e / np.sqrt(Fa[:, 0] ** 2 + Fa[:, 1] ** 2 + Ftb[:, 0] ** 2 + Ftb[:, 1] ** 2)


def _triplet_cameras(theta: np.ndarray, base: list[TrueCamera]) -> list[TrueCamera]:
    """Cameras of parameters theta = (log-focal offsets (3), rotation offsets of cameras 1, 2
    (3 each, left-multiplied), centre offsets of cameras 1, 2 (3 each)) about ``base``; camera 0's
    pose is the gauge."""
    out = []
    for k, c in enumerate(base):
        K = c.K.copy()
        K[0, 0] = K[1, 1] = c.K[0, 0] * np.exp(theta[k])
        if k == 0:
            out.append(TrueCamera(K, c.R, c.t))
            continue
        R = _rotation(theta[3 + 3 * (k - 1):6 + 3 * (k - 1)]) @ c.R
        C = c.centre + theta[9 + 3 * (k - 1):12 + 3 * (k - 1)]
        out.append(TrueCamera(K, R, -R @ C))
    return out


def _pair_residuals(theta, base, pairs_xy) -> np.ndarray:
    cams = _triplet_cameras(theta, base)
    res = []
    for (a, b), (xa, xb) in pairs_xy.items():
        if len(xa):
            res.append(sampson_distances(fundamental(cams[a], cams[b]), xa, xb))
    return np.concatenate(res) if res else np.zeros(0)


def _jacobian(fun, n: int, step: float = 1e-6) -> np.ndarray:
    cols = []
    for k in range(n):
        e = np.zeros(n)
        e[k] = step
        cols.append((fun(e) - fun(-e)) / (2 * step))
    return np.column_stack(cols)


def _marginal_std(J: np.ndarray, first: int, sigma: float) -> np.ndarray:
    """Cramer-Rao standard deviations of the first ``first`` parameters of a least-squares
    problem of Jacobian J (residuals of standard deviation sigma), the others (nuisance, with
    gauge freedoms) eliminated: sigma^2 times the inverse of the Schur complement."""
    A, B = J[:, :first], J[:, first:]
    if B.shape[1]:
        # Project A's columns off B's column space (rank-revealing: the gauge's null directions).
        U, s, _ = np.linalg.svd(B, full_matrices=False)
        U = U[:, s > 1e-9 * s.max()] if s.size and s.max() > 0 else U[:, :0]
        A = A - U @ (U.T @ A)
    S = A.T @ A
    w, V = np.linalg.eigh(S)
    if w.max() <= 0:
        return np.full(first, np.inf)
    null = w <= 1e-12 * w.max()
    inv = 1.0 / np.where(null, 1.0, w)
    # A parameter with a component along a null direction is undetermined.
    var = np.array([np.inf if np.any(V[k, null] ** 2 > 1e-12) else float(np.sum(V[k] ** 2 * inv)) for k in range(first)])
    return sigma * np.sqrt(var)


def pair_direction_std(a: TrueCamera, b: TrueCamera, xa: np.ndarray, xb: np.ndarray, sigma: float) -> float:
    """Cramer-Rao standard deviation (radians) of a pair's translation direction from its
    matches (focal lengths known, rotation a nuisance): large for (near) pure rotation."""
    if len(xa) < 8:
        return np.inf
    C = b.centre - a.centre
    baseline = np.linalg.norm(C)
    if baseline == 0:
        return np.inf
    # Two directions perpendicular to the baseline, scaled so that a unit step is one radian.
    p1 = np.cross(C, [1.0, 0.0, 0.0] if abs(C[0]) < 0.9 * baseline else [0.0, 1.0, 0.0])
    p1 *= baseline / np.linalg.norm(p1)
    p2 = np.cross(C / baseline, p1)

    def fun(d):
        R = _rotation(d[2:5]) @ b.R
        cb = b.centre + d[0] * p1 + d[1] * p2
        return sampson_distances(fundamental(a, TrueCamera(b.K, R, -R @ cb)), xa, xb)

    J = _jacobian(fun, 5)
    s = _marginal_std(J, 2, sigma)
    return float(np.max(s))


def _separate_residuals(theta, base, pairs_xy) -> np.ndarray:
    """As ``_pair_residuals`` with each pair's own relative pose (theta: 3 log-focal offsets,
    then 6 per pair (0,1), (0,2), (1,2)): the information of three separately estimated F's."""
    res = []
    for p, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
        if (a, b) not in pairs_xy or not len(pairs_xy[(a, b)][0]):
            continue
        ca, cb = base[a], base[b]
        Ka, Kb = ca.K.copy(), cb.K.copy()
        Ka[0, 0] = Ka[1, 1] = ca.K[0, 0] * np.exp(theta[a])
        Kb[0, 0] = Kb[1, 1] = cb.K[0, 0] * np.exp(theta[b])
        R = _rotation(theta[3 + 6 * p:6 + 6 * p]) @ cb.R
        C = cb.centre + theta[6 + 6 * p:9 + 6 * p]
        res.append(sampson_distances(fundamental(TrueCamera(Ka, ca.R, ca.t), TrueCamera(Kb, R, -R @ C)), *pairs_xy[(a, b)]))
    return np.concatenate(res) if res else np.zeros(0)


def track_bound(world: World, views, usable_pairs, sigma: float) -> np.ndarray:
    """Cramer-Rao standard deviations of the three log focal lengths from reprojection errors
    (bundle adjustment: the cameras and every point, the points eliminated per point): the
    information of the pairs' matches and of the three-view tracks they link, i.e. also the
    trifocal information that pairwise epipolar geometry lacks. A point's observation counts in
    a view when one of the ``usable_pairs`` (indices into (0,1), (0,2), (1,2)) matches it there."""
    base = [world.cameras[v] for v in views]
    obs: dict[int, set] = {}
    for q, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
        if not usable_pairs[q]:
            continue
        i, j = views[a], views[b]
        key, (ka, kb) = ((i, j), (0, 1)) if i < j else ((j, i), (1, 0))
        m = world.matches[key][world.true_match[key]]
        for p in world.point_ids[key[0]][m[:, 0]]:
            obs.setdefault(int(p), set()).update((a, b))
    pts = np.array(sorted(obs), dtype=np.int64)
    if len(pts) == 0:
        return np.full(3, np.inf)
    mask = np.array([[k in obs[int(p)] for k in range(3)] for p in pts])  # (P, 3)
    X0 = world.points[pts]

    def residuals(theta, X):
        cams = _triplet_cameras(theta, base)
        with np.errstate(all="ignore"):
            r = np.stack([project(c, X) for c in cams], axis=1)  # (P, 3, 2)
        return np.where(mask[:, :, None], r, 0.0).reshape(len(X), 6)

    h = 1e-6
    A = np.stack([(residuals(e, X0) - residuals(-e, X0)) / (2 * h) for e in h * np.eye(15)], axis=2)  # (P, 6, 15)
    scale = np.linalg.norm(X0, axis=1).max() + 1.0
    B = np.stack([(residuals(np.zeros(15), X0 + d) - residuals(np.zeros(15), X0 - d)) / (2 * h * scale) for d in h * scale * np.eye(3)],
                 axis=2)  # (P, 6, 3)
    BtB = np.einsum("pki,pkj->pij", B, B)
    BtA = np.einsum("pki,pkj->pij", B, A)
    inv = np.linalg.pinv(BtB, rcond=1e-10)
    info = np.einsum("pki,pkj->ij", A, A) - np.einsum("pki,pkl,plj->ij", BtA, inv, BtA)
    w, V = np.linalg.eigh(0.5 * (info + info.T))
    J = (np.sqrt(np.maximum(w, 0.0))[:, None] * V.T)  # J^T J = info
    return _marginal_std(J, 3, sigma)


@dataclass
class Identifiability:
    #: (3,) Cramer-Rao std of each log focal length, the three pairs sharing one motion (joint).
    focal_std: np.ndarray
    identifiable: np.ndarray  # (3,) bool: focal_std < IDENTIFIABLE_STD
    #: (3,) the same with each pair's own relative pose: the information of three F's taken
    #: separately (the paper's Eq. 5 uses only this; singular under simultaneous fixation).
    separate_std: np.ndarray
    pairs_used: tuple[bool, bool, bool]  # pairs (0,1), (0,2), (1,2) with usable epipolar geometry
    direction_std: tuple[float, float, float]
    #: (3,) the bound of bundle adjustment on the same matches and the tracks they link (also
    #: the trifocal information); None unless asked for (``tracks=True``).
    track_std: np.ndarray | None = None


def identifiability(world: World, views, *, sigma: float | None = None, tracks: bool = False) -> Identifiability:
    """Whether each camera's focal length is determined by the triplet ``views``' matches.

    The Cramer-Rao bound of the triplet's epipolar geometry: the noise-free Sampson distances of
    the true matches of the three pairs are the first-order maximum-likelihood residuals of
    the uncalibrated three-view model with the points eliminated; their Jacobian J with respect
    to (log f0, log f1, log f2, the rotations and centres of cameras 1, 2; camera 0 is the
    gauge, the global scale a null direction) gives the covariance sigma^2 (J^T J)^-1 of any
    unbiased estimator, the motion eliminated by the Schur complement. A camera is identifiable
    when its log focal length's standard deviation is below ``IDENTIFIABLE_STD`` (1 %): a
    correct solver is then within 2 % in 95 % of noise draws. A singular configuration
    (fixation: the three optical axes through one point; forward motion: axes along the
    baseline; parallel axes) has a null direction in the focal lengths, and near it the bound
    grows without limit. Pairs whose own translation direction is undetermined (std above
    ``PAIR_DIRECTION_STD``: pure rotation) are left out: their matches determine a homography,
    not a fundamental matrix, and a method through fundamental matrices (the paper's, the
    initialiser's) cannot use them, so the bound counts only the epipolar information.
    Simultaneous fixation is singular for the three F's taken separately (``separate_std``,
    the information of the paper's Eq. 5) but not for the joint model, whose shared motion
    ties the pairs together: there it is only weaker (measured: 2-3x the bound of nearby
    generic aims). Collinear centres leave the ratio of the baselines to the tracks but not the focal lengths
    (each pair's F determines its two focal lengths unless its axes meet): they are flagged
    only when the axes also meet or are parallel."""
    sigma = world.noise_px if sigma is None else float(sigma)
    base = [world.cameras[v] for v in views]
    pairs_xy, used, dstd = {}, [], []
    for a, b in ((0, 1), (0, 2), (1, 2)):
        i, j = views[a], views[b]
        key = (i, j) if i < j else (j, i)
        xi, xj = world.pair(*key, noisy=False)
        if i > j:
            xi, xj = xj, xi
        d = pair_direction_std(base[a], base[b], xi, xj, sigma)
        ok = d <= PAIR_DIRECTION_STD
        used.append(ok)
        dstd.append(d)
        if ok:
            pairs_xy[(a, b)] = (xi, xj)
    if not pairs_xy:
        std = sep = np.full(3, np.inf)
    else:
        std = _marginal_std(_jacobian(lambda th: _pair_residuals(th, base, pairs_xy), 15), 3, sigma)
        sep = _marginal_std(_jacobian(lambda th: _separate_residuals(th, base, pairs_xy), 21), 3, sigma)
    track = track_bound(world, views, used, sigma) if tracks else None
    return Identifiability(std, std < IDENTIFIABLE_STD, sep, tuple(used), tuple(dstd), track)
