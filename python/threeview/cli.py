"""Command-line interface: ``threeview demo`` (built-in synthetic example)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .cameras import decompose, two_view
from .fundamental import fundamental_8point
from .points import reconstruct_points
from .errors import InvalidInputError, ThreeViewError
from .synthetic import random_scene, rotation_angle_deg

PAIRS = ((0, 1), (0, 2), (1, 2))


def _demo(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    # Cameras 0 and 2 aim at the same point: a fixating pair, the paper's motivating case.
    scene = random_scene(rng, image_size=(1024, 768), focal_lengths=args.focal, n_points=args.points, fixate=(0, 2))
    w, h = scene.image_size
    matches = [scene.matches(i, j, args.noise, rng) for i, j in PAIRS]
    # F from the noisy matches (8-point); exact F when there is no noise.
    Fs = [fundamental_8point(a, b) if args.noise > 0 else scene.fundamental(i, j) for (i, j), (a, b) in zip(PAIRS, matches)]
    rots, centres, focals = scene.relative_truth()
    print(f"threeview {__version__} demo: synthetic scene, {w}x{h} px, {args.points} points, noise {args.noise} px, seed {args.seed}")
    print("cameras 0 and 2 fixate the same point (two-view self-calibration is degenerate for that pair)\n")
    try:
        res = decompose(*Fs, *matches, image_size=(w, h), focal_mode=args.focal_mode)
    except ThreeViewError as exc:
        print(f"three-view: failed: {exc}")
        return 1
    print("three-view (Kanazawa-Sugaya-Kanatani 2014)")
    print(f"{'camera':>8} {'f true':>10} {'f est':>10} {'rot err':>10} {'centre err':>11}")
    for i, c in enumerate(res.cameras):
        print(
            f"{i:>8} {focals[i]:>10.2f} {c.focal_length:>10.2f} {rotation_angle_deg(c.R, rots[i]):>9.4f}d"
            f" {np.linalg.norm(c.centre - centres[i]):>11.2e}"
        )
    print(f"focal Hessian condition {res.focal.condition:.3g}, motion sweeps {res.motion.iterations}, "
          f"min centre angle {res.min_centre_angle_deg:.1f} deg")
    for wmsg in res.warnings:
        print(f"warning: {wmsg}")
    # 3-D points of all three pairs in one frame (Secs. 8-9): every scene point is a keypoint
    # of every image; a third of them matched in all pairs, the rest in one pair each.
    n = len(scene.points)
    kps = [scene.project(i) + rng.normal(scale=args.noise, size=(n, 2)) for i in range(3)]
    ids = np.arange(n)
    links = [np.c_[ids, ids][(ids % 4 == 0) | (ids % 4 == k + 1)] for k in range(3)]
    cloud = reconstruct_points(res, kps, links)
    X = truth_points(scene)
    order = np.max(cloud.keypoint_ids, axis=1)
    err = np.linalg.norm(cloud.xyz - X[order], axis=1) / np.linalg.norm(X[order], axis=1)
    print(f"\npoints: {cloud!r}")
    print(f"        3-D error relative to the truth (scale |C1| = 1): median {np.median(err):.2e}")
    print("\ntwo-view baseline (Bougnoux + essential matrix), per pair")
    print(f"{'pair':>8} {'f_i true':>10} {'f_i est':>10} {'f_j true':>10} {'f_j est':>10} {'rot err':>10}")
    for (i, j), F, (a, b) in zip(PAIRS, Fs, matches):
        try:
            tv = two_view(F, a, b, image_size=(w, h), cameras=(i, j))
        except ThreeViewError as exc:
            print(f"{str(i) + str(j):>8}  failed: {exc}")
            continue
        rel = rots[j] @ rots[i].T
        print(f"{str(i) + str(j):>8} {focals[i]:>10.2f} {tv.focal_lengths[0]:>10.2f} {focals[j]:>10.2f} {tv.focal_lengths[1]:>10.2f}"
              f" {rotation_angle_deg(tv.R, rel):>9.4f}d")
    return 0


def _reconstruct(args: argparse.Namespace) -> int:
    import cv2

    from . import pipeline

    images = []
    for path in args.images:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise InvalidInputError(f"invalid image {path}: not found or not an image file", str(path))
        images.append(img)
    print(f"threeview {__version__} reconstruct: {', '.join(str(p) for p in args.images)}", file=sys.stderr)
    rec = pipeline.reconstruct(images, principal_point=args.principal_point, same_camera=args.same_camera,
                               threshold=args.threshold, max_size=args.max_size, clahe=args.clahe)
    files = pipeline.write_outputs(rec, args.out)
    print(f"{'pair':>6} {'matches':>8} {'inliers':>8} {'sampson px':>11}  two-view")
    for r in rec.pairs:
        print(f"{r.pair[0]}{r.pair[1]:>5} {r.matches:>8} {r.inliers:>8} {r.mean_sampson_px:>11.3f}  {r.two_view}")
    print(repr(rec.cameras))
    print(repr(rec.points))
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from . import simulation

    scene = simulation.SceneParams()
    for item in args.scene:
        key, _, value = item.partition("=")
        if not hasattr(scene, key) or not value:
            raise InvalidInputError(f"invalid --scene {item!r}: known keys are {', '.join(scene.__dict__)}", "scene")
        current = getattr(scene, key)
        try:
            parsed = tuple(float(v) for v in value.split(",")) if isinstance(current, tuple) else type(current)(value)
        except ValueError:
            raise InvalidInputError(f"invalid --scene {item!r}: {value!r} is not a number", "scene") from None
        setattr(scene, key, parsed)
    sigmas = args.sigmas or simulation.DEFAULT_SIGMAS
    if args.trials < 1 or any(s < 0 for s in sigmas):
        raise InvalidInputError("invalid trials or sigmas: need trials >= 1 and sigmas >= 0", "trials")
    res = simulation.run(sigmas, args.trials, scene=scene, seed=args.seed, peers=not args.no_peers, peer_trials=args.peer_trials)
    files = simulation.write_outputs(res, args.out)
    print((args.out / "summary.md").read_text())
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def truth_points(scene) -> np.ndarray:
    """True points in the output frame: camera 0's, scaled so that |C1 - C0| = 1."""
    c0, c1 = scene.cameras[0], scene.cameras[1]
    return (c0.R @ (scene.points - c0.centre).T).T / np.linalg.norm(c1.centre - c0.centre)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="threeview", description="3-D reconstruction from three uncalibrated views")
    parser.add_argument("--version", action="version", version=f"threeview {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="decompose a built-in synthetic three-view scene and compare with the truth")
    demo.add_argument("--noise", type=float, default=0.5, help="image noise, pixels (default 0.5)")
    demo.add_argument("--seed", type=int, default=3)
    demo.add_argument("--points", type=int, default=100)
    demo.add_argument("--focal", type=float, nargs=3, default=[800.0, 1100.0, 950.0], metavar=("F0", "F1", "F2"))
    demo.add_argument("--focal-mode", choices=["free", "equal", "equal-project"], default="free")
    sim = sub.add_parser("simulate", help="reproduce the paper's simulation (Sec. 10, Figs. 7-10)")
    sim.add_argument("-o", "--out", type=Path, default=Path("simulation"), help="output folder (CSV, PNG, summary.md)")
    sim.add_argument("--trials", type=int, default=10_000, help="trials per noise level (the paper: 10,000)")
    sim.add_argument("--sigmas", type=float, nargs="+", default=None, help="noise levels in pixels (default 0.25 ... 2)")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--no-peers", action="store_true", help="skip the PoseLib peers")
    sim.add_argument("--peer-trials", type=int, default=500, help="trials per noise level for the PoseLib peers")
    sim.add_argument("--scene", nargs="*", default=[], metavar="KEY=VALUE",
                     help="scene parameters, e.g. fixation_offset=0 curvature=1 (see threeview.simulation.SceneParams)")
    rec = sub.add_parser("reconstruct", help="three images -> cameras and points (first version: no bundle adjustment)")
    rec.add_argument("images", type=Path, nargs=3, metavar="IMAGE")
    rec.add_argument("-o", "--out", type=Path, required=True, help="output folder (reconstruction.json, points.ply)")
    rec.add_argument("--principal-point", type=float, nargs=2, metavar=("CX", "CY"), help="default: the image centres")
    rec.add_argument("--same-camera", action="store_true", help="one focal length for the three images (Eq. 8)")
    rec.add_argument("--max-size", type=int, default=1536, help="features on images downscaled to this size (default 1536)")
    rec.add_argument("--threshold", type=float, default=1.0, help="RANSAC threshold, pixels of the full image")
    rec.add_argument("--clahe", action="store_true", help="CLAHE on the green channel (endoscopy)")
    args = parser.parse_args(argv)
    try:
        if args.command == "reconstruct":
            return _reconstruct(args)
        if args.command == "demo":
            return _demo(args)
        if args.command == "simulate":
            return _simulate(args)
    except ThreeViewError as exc:
        print(f"threeview: error: {exc}", file=sys.stderr)
        return 2
    return 1


if __name__ == "__main__":
    sys.exit(main())
