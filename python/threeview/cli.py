"""Command-line interface: ``threeview demo | reconstruct | simulate | sfm | calibrate``. User errors end with a
one-line message and exit status 2, never a traceback."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .cameras import two_view
from .errors import InvalidInputError, ThreeViewError
from .pipeline import CONTRAST_THRESHOLD, N_FEATURES
from .synthetic import rotation_angle_deg

PAIRS = ((0, 1), (0, 2), (1, 2))


def _print_cameras(title: str, cameras, truth=None) -> None:
    print(title)
    if truth is None:
        print(f"{'camera':>8} {'f':>10} {'cx':>8} {'cy':>8}   centre")
        for k, c in enumerate(cameras):
            C = c.centre
            print(f"{k:>8} {c.focal_length:>10.2f} {c.principal_point[0]:>8.1f} {c.principal_point[1]:>8.1f}   ({C[0]:+.4f}, {C[1]:+.4f}, {C[2]:+.4f})")
        return
    rots, centres, focals = truth
    print(f"{'camera':>8} {'f true':>10} {'f est':>10} {'f err':>8} {'rot err':>9} {'centre err':>11}")
    for k, c in enumerate(cameras):
        print(f"{k:>8} {focals[k]:>10.2f} {c.focal_length:>10.2f} {100 * (c.focal_length / focals[k] - 1):>+7.2f}% "
              f"{rotation_angle_deg(c.R, rots[k]):>8.3f}d {np.linalg.norm(c.centre - centres[k]):>11.4f}")


def _errors(cameras, truth) -> tuple[float, float]:
    rots, _, focals = truth
    return (max(abs(c.focal_length / f - 1) for c, f in zip(cameras, focals)),
            max(rotation_angle_deg(c.R, R) for c, R in zip(cameras, rots)))


def _report(rec, args) -> None:
    """The end-of-run summary: pairs, cameras, points per source, refinement."""
    print(f"\n{'pair':>6} {'matches':>8} {'inliers':>8} {'sampson px':>11}  two-view self-calibration")
    for r in rec.pairs:
        print(f"{r.pair[0]}-{r.pair[1]:<4} {r.matches:>8} {r.inliers:>8} {r.mean_sampson_px:>11.3f}  {r.two_view}")
    res = rec.cameras
    print(f"\nthree-view: focal Hessian condition {res.focal.condition:.3g} (weakest camera {res.focal.weakest_camera}), "
          f"smallest angle of the centres' triangle {res.min_centre_angle_deg:.1f} deg, {res.motion.iterations} motion sweeps")
    verdict = "reliable by its diagnostics" if rec.initial_reliable else "UNRELIABLE (see the warnings and notes)"
    print(f"initialisation: {verdict}")
    for w in res.warnings:
        print(f"warning: {w}")
    for n in rec.notes:
        if not n.startswith("initialisation candidates"):
            print(f"note: {n}")
    if rec.candidates:
        print("initialisation candidates (score: mean truncated squared reprojection error, px^2):")
        for c in rec.candidates:
            what = f"f = ({', '.join(f'{f:.1f}' for f in c.focal_lengths)})" if c.focal_lengths else f"failed: {c.failure}"
            print(f"  {'*' if c.chosen else ' '} {c.label:<44} {c.score:>9.3g}  {what}")
    print(repr(rec.points))


def _render_demo_images(args):
    from .render import corner_scene

    return corner_scene(seed=args.seed, noise=args.noise)


def _demo(args: argparse.Namespace) -> int:
    import cv2

    from . import pipeline

    print(f"threeview {__version__} demo: rendering three views of a textured room corner (cameras 0 and 2 fixate one point)",
          file=sys.stderr)
    scene = _render_demo_images(args)
    truth = scene.relative_truth()
    args.out.mkdir(parents=True, exist_ok=True)
    names = []
    for k, img in enumerate(scene.images):
        path = args.out / f"image{k}.png"
        if not cv2.imwrite(str(path), img):
            raise OSError(f"cannot write {path}")
        names.append(path.name)
    rec = pipeline.reconstruct(list(scene.images), max_size=None, names=names, verbose=True)
    rec = pipeline.refine(rec, verbose=True)
    _report(rec, args)
    print()
    _print_cameras("initial cameras (robust three-view initialiser) against the truth", rec.points.cameras, truth)
    print()
    _print_cameras("refined cameras (bundle adjustment) against the truth", rec.refinement.cameras, truth)
    print(f"\n{rec.refinement!r}".splitlines()[1])
    files = _write(rec, list(scene.images), args)
    ef, er = _errors(rec.refinement.cameras, truth)
    ok = ef < 0.01 and er < 0.2
    print(f"\nrefined: largest focal error {100 * ef:.2f} %, largest rotation error {er:.3f} deg: "
          f"{'within' if ok else 'NOT within'} the 1 % / 0.2 deg target")
    print(f"wrote {len(files)} outputs to {args.out}/ (open reconstruction.html in a browser)")
    return 0 if ok else 1


def _write(rec, images, args) -> list[Path]:
    from . import pipeline, plots

    files = pipeline.write_outputs(rec, args.out)
    files.append(plots.plot_matches(images, rec, args.out / "matches.png"))
    files.append(plots.plot_points(rec.points, rec.points.cameras, args.out / "points_initial.png"))
    if rec.refinement is not None:
        files.append(plots.plot_refinement(rec, args.out / "refinement.png"))
        files.append(plots.write_html(args.out / "reconstruction.html", rec.refinement.xyz, rec.points.colors,
                                      rec.refinement.cameras, rec.image_sizes))
    else:
        ok = rec.points.converged
        files.append(plots.write_html(args.out / "reconstruction.html", np.where(ok[:, None], rec.points.xyz, np.nan),
                                      rec.points.colors, rec.points.cameras, rec.image_sizes))
    return files


def _read_images(paths):
    import cv2

    images = []
    for path in paths:
        if not path.is_file():
            raise InvalidInputError(f"invalid image {path}: no such file", str(path))
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise InvalidInputError(f"invalid image {path}: not an image file OpenCV can read", str(path))
        if min(img.shape[:2]) < 32:
            raise InvalidInputError(f"invalid image {path}: {img.shape[1]}x{img.shape[0]} pixels is too small", str(path))
        images.append(img)
    return images


def _check_writable(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".threeview-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise InvalidInputError(f"invalid output folder {out}: cannot write there ({exc.strerror or exc})", "out") from None


def _reconstruct(args: argparse.Namespace) -> int:
    from . import pipeline
    from .refine import RefineOptions

    for name in ("focal_prior", "known_focal"):
        values = getattr(args, name)
        if values is not None and (len(values) not in (1, 3) or min(values) <= 0):
            raise InvalidInputError(f"invalid --{name.replace('_', '-')}: give one or three positive focal lengths, got {values}", name)
    if args.focal_prior is not None and args.known_focal is not None:
        raise InvalidInputError("invalid --focal-prior: give either --focal-prior or --known-focal, not both", "focal_prior")
    if args.features < 8:
        raise InvalidInputError(f"invalid --features: {args.features}, at least 8 are needed", "features")
    if not 0 < args.contrast_threshold < 1:
        raise InvalidInputError(f"invalid --contrast-threshold: {args.contrast_threshold}, expected a value in (0, 1)", "contrast_threshold")
    _check_writable(args.out)
    images = _read_images(args.images)
    masks = None
    if args.mask is not None:
        import cv2

        mask = cv2.imread(str(args.mask), cv2.IMREAD_GRAYSCALE)
        if mask is None:
            raise InvalidInputError(f"invalid mask {args.mask}: not found or not an image file", "mask")
        if any(mask.shape != im.shape[:2] for im in images):
            raise InvalidInputError(f"invalid mask {args.mask}: {mask.shape[1]}x{mask.shape[0]} does not match the images", "mask")
        masks = [mask] * 3
    print(f"threeview {__version__} reconstruct: {', '.join(str(p) for p in args.images)}", file=sys.stderr)
    rec = pipeline.reconstruct(images, principal_point=args.principal_point, same_camera=args.same_camera,
                               threshold=args.threshold, max_size=args.max_size or None, clahe=args.clahe, masks=masks,
                               n_features=args.features, contrast_threshold=args.contrast_threshold,
                               names=[p.name for p in args.images], mode=args.initialiser,
                               focal_prior=args.focal_prior, known_focal=args.known_focal, verbose=True)
    if not args.no_refine:
        options = RefineOptions(refine_focal_length=args.known_focal is None,
                                refine_principal_point=args.refine_principal_point, shared_camera=args.same_camera,
                                loss=args.loss, loss_scale_px=args.loss_scale, max_iterations=args.iterations,
                                outlier_px=None if args.outlier_px <= 0 else args.outlier_px)
        rec = pipeline.refine(rec, options, verbose=True)
    _report(rec, args)
    print()
    _print_cameras("initial cameras (robust three-view initialiser; camera 0 = world, |C1| = 1)", rec.points.cameras)
    if rec.refinement is not None:
        print()
        _print_cameras("refined cameras (bundle adjustment)", rec.refinement.cameras)
        print(f"{rec.refinement!r}".splitlines()[0])
        for w in rec.refinement.warnings:
            print(f"warning: {w}")
    files = _write(rec, images, args)
    if args.compare_two_view:
        files.append(_compare_two_view(rec, args.out / "two_view.png"))
    print(f"\nwrote {len(files)} outputs to {args.out}/")
    return 0


def _compare_two_view(rec, path: Path) -> Path:
    """Each pair reconstructed alone (two-view self-calibration), as in the paper's Fig. 12(b)-(d)."""
    from . import plots
    from .cameras import Camera
    from .points import triangulate

    panels = []
    pp = [c.principal_point for c in rec.cameras.cameras]
    for r in rec.pairs:
        i, j = r.pair
        p, q = rec.keypoints[i][r.inlier_matches[:, 0]], rec.keypoints[j][r.inlier_matches[:, 1]]
        try:
            tv = two_view(r.F, p, q, principal_points=[pp[i], pp[j]], f0=rec.cameras.f0, cameras=(i, j))
        except ThreeViewError as exc:
            panels.append(((i, j), None, None, f"two-view fails: {exc}"))
            continue
        ci = Camera(tv.focal_lengths[0], pp[i], np.eye(3), np.zeros(3))
        cj = Camera(tv.focal_lengths[1], pp[j], tv.R, tv.t)
        obs = np.full((len(p), 3, 2), np.nan)
        obs[:, 0], obs[:, 1] = p, q
        cloud = triangulate((ci, cj, ci), obs)
        panels.append(((i, j), cloud.xyz[cloud.converged], (ci, cj), f"f{i}={tv.focal_lengths[0]:.0f}, f{j}={tv.focal_lengths[1]:.0f}, "
                       f"{int(cloud.converged.sum())} points"))
    return plots.plot_two_view(panels, path)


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


def _sfm(args: argparse.Namespace) -> int:
    import cv2

    from . import sfm

    mask = None
    if args.mask is not None:
        mask = cv2.imread(str(args.mask), cv2.IMREAD_GRAYSCALE)
        if mask is None:
            raise InvalidInputError(f"invalid mask {args.mask}: not found or not an image file", "mask")
    _check_writable(args.out)
    options = sfm.SfmOptions(camera=args.camera, window=args.window, sequence=args.sequence, per_image=args.triplets_per_image or None,
                             focal_prior=args.focal_prior, known_focal=args.known_focal, principal_point=args.principal_point,
                             n_features=args.features, contrast_threshold=args.contrast_threshold, max_size=args.max_size or None,
                             threshold=args.threshold, clahe=args.clahe, mask=mask, step=args.step,
                             keyframes=False if args.all_frames else None, seed=args.seed)
    print(f"threeview {__version__} sfm: {args.input}", file=sys.stderr)
    result = sfm.sfm(args.input, args.out, options)
    print(f"\n{'image':<28} {'registered':>10} {'f self-cal':>11} {'+-':>7} {'f mapped':>10}")
    for entry in result.report["images"]:
        cal = entry["self_calibration"]
        f = f"{cal['focal_length']:.1f}" if cal["focal_length"] else "-"
        sd = f"{100 * cal['rel_std']:.2g}%" if cal["rel_std"] is not None else "-"
        mapped = f"{entry['mapped']['focal_length']:.1f}" if entry["registered"] else "-"
        print(f"{entry['name'][-28:]:<28} {'yes' if entry['registered'] else 'NO':>10} {f:>11} {sd:>7} {mapped:>10}")
        if not entry["registered"]:
            print(f"    not registered: {entry['not_registered_because']}")
    for cam in result.report["cameras"]:
        if not cam["determined"] or len(result.report["cameras"]) == 1:
            print(f"camera of {', '.join(cam['images'][:3])}{' ...' if len(cam['images']) > 3 else ''}: {cam['statement']}")
    print(f"\nregistered {result.report['registered'] or 0} of {len(result.names)} images; wrote {len(result.report['files'])} outputs to {args.out}/")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from . import sfm

    cals, triplets, names, _ = sfm.calibrate(args.database, single_camera=args.single_camera, per_image=args.triplets_per_image or None,
                                             focal_prior=args.focal_prior, write=not args.dry_run)
    print(f"{len(triplets)} triplets, {sum(t.reliable for t in triplets)} reliable")
    for cal in cals:
        who = ", ".join(names[v] for v in cal.images[:3]) + (" ..." if len(cal.images) > 3 else "")
        print(f"{who}: {cal.statement}")
    print("dry run: the database is unchanged" if args.dry_run else f"wrote the focal lengths as priors into {args.database}")
    return 0


def truth_points(scene) -> np.ndarray:
    """True points in the output frame: camera 0's, scaled so that |C1 - C0| = 1."""
    c0, c1 = scene.cameras[0], scene.cameras[1]
    return (c0.R @ (scene.points - c0.centre).T).T / np.linalg.norm(c1.centre - c0.centre)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="threeview", description="3-D reconstruction from three uncalibrated views")
    parser.add_argument("--version", action="version", version=f"threeview {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="render three views of a textured synthetic scene, reconstruct them, compare with the truth")
    demo.add_argument("-o", "--out", type=Path, default=Path("threeview-demo"), help="output folder (default threeview-demo)")
    demo.add_argument("--seed", type=int, default=0, help="texture seed")
    demo.add_argument("--noise", type=float, default=1.5, help="grey-level noise added to the images (default 1.5)")
    sim = sub.add_parser("simulate", help="reproduce the paper's simulation (Sec. 10, Figs. 7-10)")
    sim.add_argument("-o", "--out", type=Path, default=Path("simulation"), help="output folder (CSV, PNG, summary.md)")
    sim.add_argument("--trials", type=int, default=10_000, help="trials per noise level (the paper: 10,000)")
    sim.add_argument("--sigmas", type=float, nargs="+", default=None, help="noise levels in pixels (default 0.25 ... 2)")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--no-peers", action="store_true", help="skip the PoseLib peers")
    sim.add_argument("--peer-trials", type=int, default=500, help="trials per noise level for the PoseLib peers")
    sim.add_argument("--scene", nargs="*", default=[], metavar="KEY=VALUE",
                     help="scene parameters, e.g. fixation_offset=0 curvature=1 (see threeview.simulation.SceneParams)")
    rec = sub.add_parser("reconstruct", help="three images -> cameras, points, bundle adjustment, COLMAP model and plots")
    rec.add_argument("images", type=Path, nargs=3, metavar="IMAGE")
    rec.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    rec.add_argument("--principal-point", type=float, nargs=2, metavar=("CX", "CY"), help="default: the image centres")
    rec.add_argument("--same-camera", action="store_true", help="one camera for the three images: one focal length (Eq. 8), shared in bundle adjustment")
    rec.add_argument("--max-size", type=int, default=1536, help="features on images downscaled to this size (default 1536; 0: full size)")
    rec.add_argument("--threshold", type=float, default=1.0, help="RANSAC threshold, pixels of the full image")
    rec.add_argument("--features", type=int, default=N_FEATURES, help=f"most SIFT features per image (default {N_FEATURES})")
    rec.add_argument("--contrast-threshold", type=float, default=CONTRAST_THRESHOLD,
                     help=f"OpenCV SIFT contrast threshold (default {CONTRAST_THRESHOLD}, about COLMAP's density; "
                          "OpenCV's own default 0.04 gives fewer, stronger features)")
    rec.add_argument("--clahe", action="store_true", help="CLAHE on the green channel (endoscopy)")
    rec.add_argument("--mask", type=Path, help="validity mask image (non-zero = use), e.g. an endoscope's circular field of view")
    rec.add_argument("--focal-prior", type=float, nargs="+", metavar="F",
                     help="approximate focal length(s) in pixels (one or three): an extra initialisation candidate, "
                          "used when it explains the matches better (and when the F's give imaginary focal lengths), "
                          "and a weak prior in the joint refinement that holds focal lengths the views do not "
                          "determine (e.g. an endoscope moving forward) near it")
    rec.add_argument("--known-focal", type=float, nargs="+", metavar="F",
                     help="calibrated focal length(s) in pixels (one or three): used by every candidate and held in bundle adjustment")
    rec.add_argument("--initialiser", choices=["robust", "paper"], default="robust",
                     help="robust (default: candidates scored by reprojection error) or the paper's method exactly")
    rec.add_argument("--no-refine", action="store_true", help="skip bundle adjustment")
    rec.add_argument("--refine-principal-point", action="store_true", help="also refine the principal points (held if they drift)")
    rec.add_argument("--loss", choices=["trivial", "soft_l1", "cauchy", "huber"], default="cauchy", help="robust loss (default cauchy)")
    rec.add_argument("--loss-scale", type=float, default=1.0, help="robust loss scale, pixels (default 1)")
    rec.add_argument("--outlier-px", type=float, default=4.0, help="delete observations above this error after the first pass (0: keep all)")
    rec.add_argument("--iterations", type=int, default=100, help="bundle adjustment iterations per pass (default 100)")
    rec.add_argument("--compare-two-view", action="store_true", help="also plot each pair's own two-view reconstruction (two_view.png)")
    from .sfm.run import SFM_FEATURES

    sf = sub.add_parser("sfm", help="a photo set or a video: self-calibrated from its triplets, then mapped by pycolmap")
    sf.add_argument("input", help="a folder of images, a glob pattern in quotes, or a video file")
    sf.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    sf.add_argument("--camera", choices=["per-image", "single"], default=None,
                    help="one focal length per image (default for photo sets) or one for all (default for videos)")
    sf.add_argument("--sequence", action="store_true", help="the images are a sequence in name order: match each with the next --window")
    sf.add_argument("--window", type=int, default=None, help="match each image with the next N only (default: every pair; videos 8)")
    sf.add_argument("--step", type=int, default=1, help="use every N-th image or video frame (default 1)")
    sf.add_argument("--all-frames", action="store_true", help="videos: keep every frame at --step (default: keyframes by parallax)")
    sf.add_argument("--triplets-per-image", type=int, default=4, help="strongest triplets kept per image (default 4; 0: all)")
    sf.add_argument("--focal-prior", type=float, help="approximate focal length (pixels), used where the images do not determine it")
    sf.add_argument("--known-focal", type=float, help="calibrated focal length (pixels), held by the mapper")
    sf.add_argument("--principal-point", type=float, nargs=2, metavar=("CX", "CY"), help="default: the image centres")
    sf.add_argument("--max-size", type=int, default=1536, help="features on images downscaled to this size (default 1536; 0: full size)")
    sf.add_argument("--features", type=int, default=SFM_FEATURES, help=f"most SIFT features per image (default {SFM_FEATURES}, COLMAP's)")
    sf.add_argument("--contrast-threshold", type=float, default=CONTRAST_THRESHOLD, help=f"SIFT contrast threshold (default {CONTRAST_THRESHOLD})")
    sf.add_argument("--threshold", type=float, default=1.0, help="RANSAC threshold, pixels of the full image")
    sf.add_argument("--clahe", action="store_true", help="CLAHE on the green channel (endoscopy)")
    sf.add_argument("--mask", type=Path, help="validity mask image (non-zero = use), the same for every image")
    sf.add_argument("--seed", type=int, default=0)
    cal = sub.add_parser("calibrate", help="self-calibrate the cameras of a COLMAP database from its two-view geometries; "
                                           "write the focal lengths into it as priors")
    cal.add_argument("database", type=Path, help="a COLMAP database.db with features, matches and two-view geometries")
    cal.add_argument("--single-camera", action="store_true",
                     help="one focal length for all images (default: one per camera of the database)")
    cal.add_argument("--triplets-per-image", type=int, default=4, help="strongest triplets kept per image (default 4; 0: all)")
    cal.add_argument("--focal-prior", type=float, help="written where the images do not determine the focal length "
                                                       "(default: 1.2 x the image size, COLMAP's guess)")
    cal.add_argument("--dry-run", action="store_true", help="print the focal lengths, leave the database unchanged")
    args = parser.parse_args(argv)
    try:
        if args.command == "sfm":
            return _sfm(args)
        if args.command == "calibrate":
            return _calibrate(args)
        if args.command == "reconstruct":
            return _reconstruct(args)
        if args.command == "demo":
            return _demo(args)
        if args.command == "simulate":
            return _simulate(args)
    except ThreeViewError as exc:
        print(f"threeview: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"threeview: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("threeview: interrupted", file=sys.stderr)
        return 130
    return 1


if __name__ == "__main__":
    sys.exit(main())
