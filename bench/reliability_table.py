"""Runs each kind of bad input and degenerate geometry through the Python API N times and
prints the Markdown table of docs/reliability.md: what threeview answered (error type, or
reliable / unreliable with the warning), and crashes (any exception that is not a
threeview error, including InternalError), hangs (a call over HANG_S seconds) and NaN (a success
output with NaN or infinity), which must all be 0.

    python bench/reliability_table.py [N]
"""

from __future__ import annotations

import collections
import sys
import time

import numpy as np

import threeview
from threeview.synthetic import Scene, TrueCamera, look_at, random_scene
from threeview.views import PAIRS

SIZE = (1024, 768)
PP = np.array([(SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2])
HANG_S = 10.0


def camera(f, R, centre):
    K = np.array([[f, 0, PP[0]], [0, f, PP[1]], [0, 0, 1.0]])
    return TrueCamera(K, R, -R @ centre)


def cloud(rng, n=60):
    return rng.uniform(-1, 1, size=(n, 3))


def focal(rng):
    return 1024 * rng.uniform(0.6, 1.6)


def noisy(scene, rng, sigma=0.5):
    """Matches with noise and F fitted to them (the 8-point method), as a user would have."""
    m = [scene.matches(i, j, sigma, rng) for i, j in PAIRS]
    return [threeview.fundamental_8point(a, b) for a, b in m], m


def exact(scene, rng):
    return [scene.fundamental(i, j) for i, j in PAIRS], [scene.matches(i, j) for i, j in PAIRS]


def generic(rng):
    return noisy(random_scene(rng), rng)


def pure_rotation(rng):
    c = np.array([0, 0, -4.0])
    cams = [camera(focal(rng), look_at(c, np.r_[rng.uniform(-0.4, 0.4, 2), 0], rng.uniform(-0.3, 0.3)), c) for _ in range(3)]
    return noisy(Scene(tuple(cams), cloud(rng), SIZE), rng)


def pure_translation(rng):
    R = look_at(np.zeros(3), np.array([0, 0, 1.0]), rng.uniform(-0.3, 0.3))
    cams = [camera(focal(rng), R, np.r_[rng.uniform(-1, 1, 2), rng.uniform(-5, -3)]) for _ in range(3)]
    return noisy(Scene(tuple(cams), cloud(rng), SIZE), rng)


def simultaneous_fixation(rng):
    return noisy(random_scene(rng, fixate=(0, 1, 2)), rng)


def simultaneous_fixation_exact(rng):
    return exact(random_scene(rng, fixate=(0, 1, 2)), rng)


def isosceles_scene(rng):
    d, a, f = rng.uniform(3, 5), rng.uniform(0.3, 0.6), focal(rng)
    c0, c1 = np.array([-np.sin(a), 0, -np.cos(a)]) * d, np.array([np.sin(a), 0, -np.cos(a)]) * d
    c2 = np.array([rng.uniform(-1, 1), 1.5, -4.0])
    cams = [camera(f, look_at(c0, np.zeros(3), 0.1), c0), camera(f, look_at(c1, np.zeros(3), -0.1), c1),
            camera(focal(rng), look_at(c2, np.array([0.8, -0.8, 0.5])), c2)]
    return Scene(tuple(cams), cloud(rng), SIZE)


def isosceles(rng):
    return exact(isosceles_scene(rng), rng)


def collinear(rng):
    u = np.array([1.0, rng.uniform(-0.2, 0.2), 0])
    u /= np.linalg.norm(u)
    base = np.array([0, 0, -4.0])
    centres = [base - u, base + np.array([0, 0, rng.uniform(-0.03, 0.03)]), base + u * rng.uniform(1.5, 2.5)]
    cams = [camera(focal(rng), look_at(c, np.r_[rng.uniform(-0.4, 0.4, 2), 0], rng.uniform(-0.3, 0.3)), c) for c in centres]
    return noisy(Scene(tuple(cams), cloud(rng), SIZE), rng)


def corrupt(k, value):
    """A generic exact problem with argument k replaced by value(rng, Fs, m)."""
    def make(rng):
        Fs, m = exact(random_scene(rng), rng)
        args = list(Fs) + list(m)
        args[k] = value(rng, args[k])
        return args[:3], args[3:]
    return make


def with_inf(rng, m):
    a = m[0].copy()
    a[rng.integers(len(a)), rng.integers(2)] = rng.choice([np.inf, -np.inf, np.nan])
    return a, m[1]


def random_triple(rng):
    Fs = []
    for _ in range(3):
        U, _, Vt = np.linalg.svd(rng.normal(size=(3, 3)))
        Fs.append(U @ np.diag([1, rng.uniform(0.2, 1), 0]) @ Vt)
    return Fs, exact(random_scene(rng), rng)[1]


# (kind, problem builder, keyword overrides of decompose)
DECOMPOSE_KINDS = [
    ("F with NaN", corrupt(0, lambda r, F: np.where(r.random((3, 3)) < 0.3, np.nan, F)), {}),
    ("F zero", corrupt(1, lambda r, F: np.zeros((3, 3))), {}),
    ("F rank 3 (random)", corrupt(2, lambda r, F: r.normal(size=(3, 3))), {}),
    ("F rank 1", corrupt(0, lambda r, F: np.outer(r.normal(size=3), r.normal(size=3))), {}),
    ("F shape (2, 3)", corrupt(1, lambda r, F: F[:2]), {}),
    ("F complex", corrupt(2, lambda r, F: F * 1j), {}),
    ("F of strings", corrupt(0, lambda r, F: [["a"] * 3] * 3), {}),
    ("matches with NaN/Inf", corrupt(3, with_inf), {}),
    ("matches of unequal length", corrupt(4, lambda r, m: (m[0], m[1][:-1])), {}),
    ("3 matches (5 needed)", corrupt(5, lambda r, m: (m[0][:3], m[1][:3])), {}),
    ("image_size (0, 768)", generic, {"image_size": (0, 768)}),
    ("image_size NaN", generic, {"image_size": (np.nan, 768)}),
    ("principal point outside image", generic, {"principal_points": (5000.0, 10.0)}),
    ("f0 = -1", generic, {"f0": -1.0}),
    ("max_iterations = -1", generic, {"max_iterations": -1}),
    ("focal_mode = 3", generic, {"focal_mode": 3}),
    ("random inconsistent F triple", random_triple, {}),
    ("generic scene, 0.5 px (control)", generic, {}),
    ("pure rotation, 0.5 px", pure_rotation, {}),
    ("pure translation, 0.5 px", pure_translation, {}),
    ("simultaneous fixation, 0.5 px", simultaneous_fixation, {}),
    ("simultaneous fixation, exact", simultaneous_fixation_exact, {}),
    ("isosceles fixating pair, exact", isosceles, {}),
    ("nearly collinear centres, 0.5 px", collinear, {}),
]


def short(w: str) -> str:
    for key, name in (("poorly determined: Hessian", "ill-conditioned focal Hessian"), ("no parallax", "no parallax"),
                      ("pure translation", "pure translation"), ("collinear", "collinear centres"),
                      ("eigenvector of G", "baseline conflict"), ("do not fit its fundamental", "matches do not fit F")):
        if key in w:
            return name
    return w[:30]


def finite_result(res) -> bool:
    return all(np.isfinite(c.focal_length) and c.focal_length > 0 and np.all(np.isfinite(c.R)) and np.all(np.isfinite(c.t))
               for c in res.cameras)


def tally(call, n, rng):
    answers, crashes, hangs, nans = collections.Counter(), 0, 0, 0
    for _ in range(n):
        t = time.perf_counter()
        try:
            answer, bad = call(rng)
        except threeview.InternalError:
            answer, bad = "InternalError", False
            crashes += 1
        except threeview.ThreeViewError as exc:
            answer, bad = type(exc).__name__, False
        except Exception as exc:  # noqa: BLE001 - anything else is a crash of the API
            answer, bad = f"crash: {type(exc).__name__}", False
            crashes += 1
        hangs += time.perf_counter() - t > HANG_S
        nans += bad
        answers[answer] += 1
    return answers, crashes, hangs, nans


def decompose_call(build, kw):
    def call(rng):
        Fs, m = build(rng)
        res = threeview.decompose(*Fs, *m, **({"image_size": SIZE} | kw))
        if res.reliable:
            return "reliable", not finite_result(res)
        return "unreliable: " + ", ".join(sorted({short(w) for w in res.warnings})), not finite_result(res)
    return call


def other_calls():
    def two_view_isosceles(rng):
        s = isosceles_scene(rng)
        tv = threeview.two_view(s.fundamental(0, 1), *s.matches(0, 1), image_size=SIZE)
        return "solved", not np.all(np.isfinite(tv.focal_lengths))

    def ransac_random(rng):
        p = rng.uniform(0, 1000, size=(2, 40, 2))
        F, mask, info = threeview.find_fundamental(p[0], p[1], 1.0, 0.99, 500)
        return "solved", not np.all(np.isfinite(F))

    def ransac_bad_options(rng):
        Fs, m = generic(rng)
        threeview.find_fundamental(m[0][0], m[0][1], threshold=-1.0)
        return "solved", False

    def triangulate_nasty(rng):
        Fs, m = exact(random_scene(rng), rng)
        res = threeview.decompose(*Fs, *m, image_size=SIZE)
        obs = rng.choice([np.nan, np.inf, 0.0, 1e300, 500.0], size=(20, 3, 2))
        pc = threeview.triangulate(res, obs)
        ok = pc.converged
        return "solved", not (np.all(np.isfinite(pc.xyz[ok])) and np.all(np.isfinite(pc.error_px[ok])))

    return [
        ("two_view on the isosceles pair, exact", two_view_isosceles),
        ("find_fundamental on random points", ransac_random),
        ("find_fundamental threshold = -1", ransac_bad_options),
        ("triangulate NaN/Inf/huge observations", triangulate_nasty),
    ]


def main(n: int) -> None:
    rng = np.random.default_rng(8)
    rows = [(kind, decompose_call(build, kw)) for kind, build, kw in DECOMPOSE_KINDS] + other_calls()
    print(f"| kind | cases | threeview answered | crashes | hangs | NaN |\n|---|---:|---|---:|---:|---:|")
    total = 0
    for kind, call in rows:
        answers, crashes, hangs, nans = tally(call, n, rng)
        total += crashes + hangs + nans
        said = "; ".join(f"{a} {c}" for a, c in answers.most_common())
        print(f"| {kind} | {n} | {said} | {crashes} | {hangs} | {nans} |")
    print(f"\n{len(rows)} kinds x {n} cases; crashes + hangs + NaN = {total}")
    sys.exit(1 if total else 0)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 50)
