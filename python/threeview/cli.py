"""Command-line interface: ``threeview demo | reconstruct | batch | simulate | sfm | calibrate``.
User errors end with a one-line message and exit status 2, never a traceback. Every command
writes its output folder all at once: complete and verified, or not at all."""

from __future__ import annotations

import argparse
import json
import sys
from contextlib import contextmanager
from dataclasses import fields as dataclass_fields
from pathlib import Path

import numpy as np

from . import __version__
from .errors import InvalidInputError, ThreeViewError
from .lens import CAMERA_MODELS, DEFAULT_CAMERA_MODEL
from .features import CONTRAST_THRESHOLD, N_FEATURES
from .options import ReconstructOptions
from .outputs import OutputFolder
from .synthetic import rotation_angle_deg
#: Exit status of ``reconstruct --strict`` when the result is unreliable (0 done, 1 the demo missed
#: its target, 2 an error, 130 interrupted).
EXIT_UNRELIABLE = 3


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


def _report(rec, verbose: bool = False) -> None:
    """The end-of-run summary: pairs, the verdict and its reasons, warnings and notes; with
    ``verbose`` the three-view diagnostics and the table of initialisation candidates."""
    print(f"\n{'pair':>6} {'matches':>8} {'inliers':>8} {'sampson px':>11}  two-view self-calibration")
    for r in rec.pairs:
        print(f"{r.pair[0]}-{r.pair[1]:<4} {r.matches:>8} {r.inliers:>8} {r.mean_sampson_px:>11.3f}  {r.two_view}")
    res = rec.cameras
    if verbose:
        print(f"\nthree-view: focal Hessian condition {res.focal.condition:.3g} (weakest camera {res.focal.weakest_camera}), "
              f"smallest angle of the centres' triangle {res.min_centre_angle_deg:.1f} deg, {res.motion.iterations} motion sweeps")
    verdict = "reliable by its diagnostics" if rec.initial_reliable else "UNRELIABLE"
    print(f"\ninitialisation: {verdict}")
    for reason in rec.unreliable_reasons:
        print(f"  because {reason}")
    for w in res.warnings:
        if w not in rec.unreliable_reasons:
            print(f"warning: {w}")
    for n in rec.notes:
        if not n.startswith("initialisation candidates") and n not in rec.unreliable_reasons and (verbose or not n.startswith("cameras refined")):
            print(f"note: {n}")
    if rec.candidates and verbose:
        print("initialisation candidates (score: mean truncated squared reprojection error, px^2):")
        for c in rec.candidates:
            what = f"f = ({', '.join(f'{f:.1f}' for f in c.focal_lengths)})" if c.focal_lengths else f"failed: {c.failure}"
            print(f"  {'*' if c.chosen else ' '} {c.label:<44} {c.score:>9.3g}  {what}")
    print(repr(rec.points))


def _render_demo_images(args):
    from .render import corner_scene

    return corner_scene(seed=args.seed, noise=args.noise)


def _progress(args):
    """One-line progress messages on stderr (none with --quiet or --json)."""
    from .pipeline import Stages

    return Stages(verbose=not (getattr(args, "quiet", False) or getattr(args, "json", False)))


def _output_folder(args, command: str, inputs=()) -> OutputFolder:
    settings = {k: v for k, v in vars(args).items() if k not in ("command", "out")}
    stage = _progress(args)
    say = (lambda message: print(f"  {message}", file=sys.stderr, flush=True)) if stage.verbose else None
    return OutputFolder(args.out, overwrite=args.overwrite, command=command, inputs=inputs, settings=settings, progress=say)


def _demo(args: argparse.Namespace) -> int:
    import cv2

    from . import pipeline, report

    print(f"threeview {__version__} demo: rendering three views of a textured room corner (cameras 0 and 2 fixate one point)",
          file=sys.stderr)
    with _output_folder(args, "demo") as folder:
        scene = _render_demo_images(args)
        truth = scene.relative_truth()
        names = []
        for k, img in enumerate(scene.images):
            path = folder.path / f"image{k}.png"
            if not cv2.imwrite(str(path), img):
                raise OSError(f"cannot write {path}")
            names.append(path.name)
        rec = pipeline.reconstruct(list(scene.images), max_size=None, names=names, verbose=True)
        rec = pipeline.refine(rec, verbose=True)
        _report(rec)
        print()
        _print_cameras("initial cameras (robust three-view initialiser) against the truth", rec.points.cameras, truth)
        print()
        _print_cameras("refined cameras (bundle adjustment) against the truth", rec.refinement.cameras, truth)
        print(f"\n{rec.refinement!r}".splitlines()[1])
        report.write_reconstruction(rec, list(scene.images), folder, _progress(args))
        files = folder.commit()
    ef, er = _errors(rec.refinement.cameras, truth)
    ok = ef < 0.01 and er < 0.2
    print(f"\nrefined: largest focal error {100 * ef:.2f} %, largest rotation error {er:.3f} deg: "
          f"{'within' if ok else 'NOT within'} the 1 % / 0.2 deg target")
    print(f"wrote {len(files)} outputs to {args.out}/ (open reconstruction.html in a browser)")
    return 0 if ok else 1


#: API argument -> the CLI option that sets it, where the names differ.
OPTION_OF = {"n_features": "--features", "mode": "--initialiser", "loss_scale_px": "--loss-scale", "max_iterations": "--iterations",
             "per_image": "--triplets-per-image"}


def _cli_option(exc: InvalidInputError) -> InvalidInputError:
    """The API's error for an argument, naming the option as the user typed it (--known-focal)."""
    option = OPTION_OF.get(exc.argument, f"--{str(exc.argument).replace('_', '-')}")
    return InvalidInputError(str(exc).replace(f"invalid {exc.argument}", f"invalid {option}", 1), exc.argument)


OPTION_FIELDS = {f.name for f in dataclass_fields(ReconstructOptions)}


@contextmanager
def _as_cli_options(fields=None):
    """Errors of the options objects made in the block named by their CLI options; with
    ``fields``, only errors of those arguments (the rest are not options)."""
    try:
        yield
    except InvalidInputError as exc:
        if fields is not None and exc.argument not in fields:
            raise
        raise _cli_option(exc) from None


def _reconstruct_options(args, principal_point=None, focal_prior=None, known_focal=None) -> ReconstructOptions:
    """``reconstruct``'s and ``batch``'s options from the command line (--max-size 0: full size)."""
    if args.max_size < 0:
        raise InvalidInputError(f"invalid --max-size: {args.max_size}, expected a size in pixels or 0 for full size", "max_size")
    with _as_cli_options():
        return ReconstructOptions(principal_point=principal_point, same_camera=args.same_camera, threshold=args.threshold,
                                  n_features=args.features, contrast_threshold=args.contrast_threshold,
                                  max_size=args.max_size or None, clahe=args.clahe, mode=args.initialiser,
                                  focal_prior=focal_prior, known_focal=known_focal, camera_model=args.camera_model)


def _refine_options(args):
    """Bundle adjustment's options from the command line (--outlier-px 0: keep every observation)."""
    from .refine import RefineOptions

    if not (np.isfinite(args.outlier_px) and args.outlier_px >= 0):
        raise InvalidInputError(f"invalid --outlier-px: {args.outlier_px}, expected a positive number (0: keep all)", "outlier_px")
    with _as_cli_options():
        return RefineOptions(refine_focal_length=args.known_focal is None, refine_principal_point=args.refine_principal_point,
                             shared_camera=args.same_camera, loss=args.loss, loss_scale_px=args.loss_scale,
                             max_iterations=args.iterations, outlier_px=None if args.outlier_px <= 0 else args.outlier_px)


def _reconstruct(args: argparse.Namespace) -> int:
    from . import pipeline, report
    from .inputs import as_images, as_masks

    if args.quiet and args.verbose:
        raise InvalidInputError("invalid --quiet: give either --quiet or --verbose, not both", "quiet")
    options = _reconstruct_options(args, args.principal_point, args.focal_prior, args.known_focal)
    refine_options = _refine_options(args)
    human = not args.json
    stage = _progress(args)
    with _output_folder(args, "reconstruct", inputs=[*args.images, *([args.mask] if args.mask else [])]) as folder:
        images, _ = as_images(args.images)
        sizes = [(im.shape[1], im.shape[0]) for im in images]
        try:
            masks = as_masks(args.mask, sizes)
        except InvalidInputError as exc:
            raise _cli_option(InvalidInputError(str(exc).replace("invalid masks", "invalid mask", 1), "mask")) from None
        if stage.verbose:
            print(f"threeview {__version__} reconstruct: {', '.join(str(p) for p in args.images)}", file=sys.stderr)
        with _as_cli_options(OPTION_FIELDS):  # the checks that need the images (ReconstructOptions.check_images)
            rec = pipeline.reconstruct(images, options, masks=masks, names=[p.name for p in args.images], verbose=stage.verbose)
        if not args.no_refine:
            rec = pipeline.refine(rec, refine_options, verbose=stage.verbose)
        if human and not args.quiet:
            _report(rec, args.verbose)
            print()
            _print_cameras("initial cameras (robust three-view initialiser; camera 0 = world, |C1| = 1)", rec.points.cameras)
            if rec.refinement is not None:
                print()
                _print_cameras("refined cameras (bundle adjustment)", rec.refinement.cameras)
                for k, (model, params) in enumerate(rec.refinement.camera_models):
                    print(f"{k:>8} {model} (COLMAP's params and pixels): " + ", ".join(f"{n} {v:.6g}" for n, v in zip(CAMERA_MODELS[model], params)))
                print(f"{rec.refinement!r}".splitlines()[0])
                for w in rec.refinement.warnings:
                    print(f"warning: {w}")
        report.write_reconstruction(rec, images, folder, stage, compare_two_view=args.compare_two_view)
        files = folder.commit()
    reliable = report.reliable(rec)
    status = EXIT_UNRELIABLE if args.strict and not reliable else 0
    if args.json:
        print(json.dumps(report.summary(rec, files=files, out=folder.target) | {"exit_status": status}, indent=2))
    elif args.quiet:
        print(f"{'reliable' if reliable else 'UNRELIABLE'}: focal lengths "
              + ", ".join(f"{c.focal_length:.1f}" for c in (rec.refinement or rec.points).cameras) + f" px; {args.out}/")
    else:
        print(f"\nwrote {len(files)} outputs to {args.out}/ (manifest.json lists them)")
        if status:
            print(f"the result is unreliable: exit status {status} (--strict)")
    return status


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
    with _output_folder(args, "simulate") as folder, _executor(args) as executor:
        print(f"threeview {__version__} simulate on {executor.describe()}", file=sys.stderr)
        res = simulation.run(sigmas, args.trials, scene=scene, seed=args.seed, peers=not args.no_peers, peer_trials=args.peer_trials,
                             executor=executor)
        with _progress(args)("writing the tables, plots and summary.md"):
            simulation.write_outputs(res, folder.path)
        files = folder.commit()
    print((args.out / "summary.md").read_text())
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _executor(args: argparse.Namespace, threads: int = 1):
    """The executor the options ask for; ``threads``: tasks at a time when it is this process."""
    from .executor import Executor

    return Executor(workers=None if args.scheduler else args.workers, scheduler=args.scheduler, threads=threads)


def _check_writable(out: Path) -> None:
    """A batch writes job by job into OUT (each job folder all at once, its summary updated at
    the end of every run): OUT must be writable."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".threeview-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise InvalidInputError(f"invalid output folder {out}: cannot write there ({exc.strerror or exc})", "out") from None


def _batch(args: argparse.Namespace) -> int:
    from . import batch

    settings = batch.Settings(_reconstruct_options(args), refine=not args.no_refine)
    jobs = batch.read_manifest(args.manifest)
    _check_writable(args.out)
    with _executor(args) as executor:
        print(f"threeview {__version__} batch: {len(jobs)} jobs on {executor.describe()}", file=sys.stderr)
        rows = batch.run_batch(jobs, args.out, settings, executor, retry_failed=args.retry_failed)
    failed = [r for r in rows if r["status"] == "failed"]
    skipped = sum(r["skipped"] for r in rows)
    for r in failed:
        print(f"failed: {r['job']}: {r['error']}: {r['message']}")
    print(f"{len(rows)} jobs: {len(rows) - len(failed)} done, {len(failed)} failed ({skipped} finished by an earlier run); "
          f"summary in {args.out / 'summary.csv'} and summary.json")
    return 1 if failed else 0


def _add_executor_options(parser: argparse.ArgumentParser, workers: int | None, why: str) -> None:
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=workers,
                       help=f"worker processes of a local Dask cluster (0: serial, in this process; default {why})")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="an existing Dask cluster, e.g. tcp://host:8786 (its workers need this threeview and the same paths)")
def _sfm(args: argparse.Namespace) -> int:
    from . import sfm
    from .images import read_mask

    mask = None if args.mask is None else read_mask(args.mask, "mask", "mask")
    with _as_cli_options():
        options = sfm.SfmOptions(camera=args.camera, camera_model=args.camera_model, window=args.window, sequence=args.sequence, pairs=args.pairs, per_image=args.triplets_per_image or None,
                                 focal_prior=args.focal_prior, use_exif=not args.ignore_exif, known_focal=args.known_focal,
                                 principal_point=args.principal_point, n_features=args.features, contrast_threshold=args.contrast_threshold, max_size=args.max_size or None,
                                 threshold=args.threshold, clahe=args.clahe, mask=mask, step=args.step,
                                 keyframes=False if args.all_frames else None, mapper=args.mapper, seed=args.seed,
                                 mapper_threads=args.mapper_threads, undistort=args.undistort)
    from .sfm.run import LOCAL_THREADS

    with _executor(args, threads=LOCAL_THREADS) as executor:
        print(f"threeview {__version__} sfm: {args.input}, features, matching and triplets on {executor.describe()}", file=sys.stderr)
        result = sfm.sfm(args.input, args.out, options, executor=executor, overwrite=args.overwrite)
    exif = any(e["self_calibration"]["image_prior"] is not None for e in result.report["images"])
    print(f"\n{'image':<28} {'registered':>10} {'f self-cal':>11} {'+-':>7} {'f mapped':>10}" + (f" {'f EXIF':>10}" if exif else ""))
    for entry in result.report["images"]:
        cal = entry["self_calibration"]
        f = f"{cal['focal_length']:.1f}" if cal["focal_length"] else "-"
        sd = f"{100 * cal['rel_std']:.2g}%" if cal["rel_std"] is not None else "-"
        mapped = f"{entry['mapped']['focal_length']:.1f}" if entry["registered"] else "-"
        carried = f" {cal['image_prior']:>10.1f}" if cal["image_prior"] is not None else f" {'-':>10}" if exif else ""
        print(f"{entry['name'][-28:]:<28} {'yes' if entry['registered'] else 'NO':>10} {f:>11} {sd:>7} {mapped:>10}{carried}")
        if not entry["registered"]:
            print(f"    not registered: {entry['not_registered_because']}")
    zoom = result.report.get("zoom")
    zooms = zoom is not None and zoom["zooms"]
    for cam in [] if zooms else result.report["cameras"]:  # a zoom's hundreds of cameras: summarised below
        if not cam["determined"] or len(result.report["cameras"]) == 1:
            print(f"camera of {', '.join(cam['images'][:3])}{' ...' if len(cam['images']) > 3 else ''}: {cam['statement']}")
    for lens in result.report["lenses"]:
        print(f"lens of {len(lens['images'])} images: {lens['statement']}" + (f" ({lens['doubt']})" if lens["doubt"] else ""))
    if len(result.report["models"]) > 1:  # one per part of the view graph (docs/sfm.md)
        for m in result.report["models"]:
            print(f"model {m['model']} ({m['sparse']}, {m['colmap']}): {m['registered']} images, {', '.join(m['images'][:3])}"
                  f"{' ...' if len(m['images']) > 3 else ''}")
    if zoom is not None:
        print(f"\n{zoom['statement']}; mapped as {zoom['mapped_as']}")
        for seg in zoom["segments"]:
            print(f"  zooms {seg['direction']} from frame {seg['first_frame']} to {seg['last_frame']}: "
                  f"{seg['focal_from']:.0f} -> {seg['focal_to']:.0f} px")
        if zooms:
            undetermined = [e["frame"] for e in zoom["frames"] if not e["determined"]]
            print(f"  focal length determined (the fit's sd <= 1 %) at {zoom['frames_determined']} of {len(zoom['frames'])} frames"
                  + (f"; not at frames {_ranges(undetermined)}, which borrow the smooth fit's" if undetermined else "")
                  + "; every frame's held by the mapper (focal_zoom.png)")
    if "frames" in result.report:
        counted = f"{result.report['frames_registered']} of {len(result.report['frames'])} frames ({len(result.names)} keyframes)"
    else:
        counted = f"{result.report['registered'] or 0} of {len(result.names)} images"
    print(f"\nregistered {counted}; wrote {len(result.report['files'])} outputs to {args.out}/")
    return 0


def _ranges(values: list[int]) -> str:
    """Sorted integers as runs: "3-7, 12, 20-22"."""
    runs: list[list[int]] = []
    for v in values:
        if runs and v == runs[-1][1] + 1:
            runs[-1][1] = v
        else:
            runs.append([v, v])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def _calibrate(args: argparse.Namespace) -> int:
    from . import sfm

    from .sfm.run import LOCAL_THREADS

    with _as_cli_options():
        options = sfm.CalibrateOptions(single_camera=args.single_camera, per_image=args.triplets_per_image or None,
                                       focal_prior=args.focal_prior, write=not args.dry_run)
    with _executor(args, threads=LOCAL_THREADS) as executor:
        cals, triplets, names, _, lenses = sfm.calibrate(args.database, options, executor=executor)
    print(f"{len(triplets)} triplets, {sum(t.reliable for t in triplets)} reliable")

    def who(images):
        return ", ".join(names[v] for v in images[:3]) + (" ..." if len(images) > 3 else "")

    for lens in lenses:
        print(f"lens of {who(lens.images)}: {lens.statement}" + (f" ({lens.doubt})" if lens.doubt else ""))
    for cal in cals:
        print(f"{who(cal.images)}: {cal.statement}")
    print("dry run: the database is unchanged" if args.dry_run
          else f"wrote the focal lengths as priors (and the radial terms that go with them) into {args.database}")
    return 0


def truth_points(scene) -> np.ndarray:
    """True points in the output frame: camera 0's, scaled so that |C1 - C0| = 1."""
    c0, c1 = scene.cameras[0], scene.cameras[1]
    return (c0.R @ (scene.points - c0.centre).T).T / np.linalg.norm(c1.centre - c0.centre)


def _add_reconstruct_parser(sub) -> argparse.ArgumentParser:
    rec = sub.add_parser("reconstruct", help="three images -> cameras, points, bundle adjustment, COLMAP model and plots",
                         description="Three images -> the three focal lengths and poses (Kanazawa et al. 2014, robust "
                                     "initialiser), the points of all three pairs, bundle adjustment (pycolmap).",
                         epilog=RECONSTRUCT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    rec.add_argument("images", type=Path, nargs=3, metavar="IMAGE")
    rec.add_argument("-o", "--out", type=Path, required=True,
                     help="output folder: written complete or not at all; an existing non-empty one is refused (see --overwrite)")
    report = rec.add_argument_group("report")
    report.add_argument("-v", "--verbose", action="store_true", help="also the three-view diagnostics and every initialisation candidate")
    report.add_argument("-q", "--quiet", action="store_true", help="no progress; one line: the verdict, the focal lengths, the folder")
    report.add_argument("--json", action="store_true", help="print one JSON summary on stdout instead of the report")
    report.add_argument("--strict", action="store_true", help=f"exit with status {EXIT_UNRELIABLE} when the result is unreliable")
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
    _add_camera_model_option(rec)
    rec.add_argument("--no-refine", action="store_true", help="skip bundle adjustment")
    rec.add_argument("--refine-principal-point", action="store_true", help="also refine the principal points (held if they drift)")
    rec.add_argument("--loss", choices=["trivial", "soft_l1", "cauchy", "huber"], default="cauchy", help="robust loss (default cauchy)")
    rec.add_argument("--loss-scale", type=float, default=1.0, help="robust loss scale, pixels (default 1)")
    rec.add_argument("--outlier-px", type=float, default=4.0, help="delete observations above this error after the first pass (0: keep all)")
    rec.add_argument("--iterations", type=int, default=100, help="bundle adjustment iterations per pass (default 100)")
    rec.add_argument("--compare-two-view", action="store_true", help="also plot each pair's own two-view reconstruction (two_view.png)")
    return rec


def _add_camera_model_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--camera-model", choices=list(CAMERA_MODELS), default=ReconstructOptions.camera_model,
                        help=f"COLMAP's camera model bundle adjustment refines (default {ReconstructOptions.camera_model}); with a "
                             "radial term the lens's distortion, self-calibrated from the three pairs, is removed before the "
                             "initialiser; a pinhole model on a distorting lens gives biased focal lengths (docs/lens.md)")


def _add_sfm_parser(sub) -> argparse.ArgumentParser:
    from .sfm.options import SFM_FEATURES
    from .sfm.retrieval import EXHAUSTIVE_UP_TO

    sf = sub.add_parser("sfm", help="a photo set or a video: self-calibrated from its triplets, then mapped by pycolmap")
    sf.add_argument("input", help="a folder of images, a glob pattern in quotes, or a video file")
    sf.add_argument("-o", "--out", type=Path, required=True,
                    help="output folder: written complete or not at all; an existing non-empty one is refused (see --overwrite)")
    sf.add_argument("--camera", choices=["per-image", "single", "zoom"], default=None,
                    help="one focal length per image (default for photo sets), one for all (default for videos), or, for a "
                         "video that may zoom, one per frame fitted smoothly over time (one for all if it does not zoom)")
    sf.add_argument("--camera-model", choices=list(CAMERA_MODELS), default=DEFAULT_CAMERA_MODEL,
                    help=f"COLMAP's camera model the mapper refines (default {DEFAULT_CAMERA_MODEL}); a model with lens distortion has "
                         "each lens's distortion self-calibrated before the triplets")
    sf.add_argument("--sequence", action="store_true", help="the images are a sequence in name order: match each with the next --window")
    sf.add_argument("--pairs", choices=["auto", "exhaustive", "retrieval"], default="auto",
                    help=f"the pairs matched: every pair, or each image's most similar ones by image retrieval (auto: retrieval "
                         f"above {EXHAUSTIVE_UP_TO} images of a photo set; with --window, retrieval adds loop pairs to it)")
    sf.add_argument("--window", type=int, default=None, help="match each image with the next N only (default: every pair; videos 8)")
    sf.add_argument("--step", type=int, default=1, help="use every N-th image or video frame (default 1)")
    sf.add_argument("--all-frames", action="store_true", help="videos: every frame at --step a keyframe, in the view graph and its triplets (default: keyframes by parallax or lost overlap; every frame is mapped either way)")
    sf.add_argument("--triplets-per-image", type=int, default=4, help="strongest triplets kept per image (default 4; 0: all)")
    sf.add_argument("--focal-prior", type=float, help="approximate focal length (pixels), used where the images do not determine it "
                                                      "(default: the images' EXIF focal length, else the triplets' estimate as a mere start, "
                                                      "else 1.2 x the image size)")
    sf.add_argument("--ignore-exif", action="store_true", help="do not use the images' EXIF focal lengths (e.g. cropped images)")
    sf.add_argument("--known-focal", type=float, help="calibrated focal length (pixels), held by the mapper")
    sf.add_argument("--principal-point", type=float, nargs=2, metavar=("CX", "CY"),
                    help="held (default: the image centres, then estimated where the images determine it, docs/sfm.md)")
    sf.add_argument("--max-size", type=int, default=1536, help="features on images downscaled to this size (default 1536; 0: full size)")
    sf.add_argument("--features", type=int, default=SFM_FEATURES, help=f"most SIFT features per image (default {SFM_FEATURES}, COLMAP's)")
    sf.add_argument("--contrast-threshold", type=float, default=CONTRAST_THRESHOLD, help=f"SIFT contrast threshold (default {CONTRAST_THRESHOLD})")
    sf.add_argument("--threshold", type=float, default=1.0, help="RANSAC threshold, pixels of the full image")
    sf.add_argument("--clahe", action="store_true", help="CLAHE on the green channel (endoscopy)")
    sf.add_argument("--mask", type=Path, help="validity mask image (non-zero = use), the same for every image")
    sf.add_argument("--mapper", choices=["incremental", "global"], default="incremental",
                    help="pycolmap's incremental mapping seeded with the best triplet (default), or its global mapping (GLOMAP)")
    sf.add_argument("--seed", type=int, default=0)
    sf.add_argument("--mapper-threads", type=int, default=0,
                    help="COLMAP's threads in the mapping (default 0: every core; 1: the same model from run to run)")
    sf.add_argument("--undistort", action="store_true",
                    help="also OUT/dense/: the registered images undistorted with their PINHOLE model, COLMAP's dense layout (time and disk: docs/sfm.md)")
    _add_executor_options(sf, 0, "0: this process, one thread per core, faster than a local cluster here: docs/batch.md")
    return sf


def _parser() -> argparse.ArgumentParser:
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
    sim.add_argument("--sigmas", type=float, nargs="+", default=None, help="noise levels in pixels (default 0.25 ... 3 in steps of 0.25)")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--no-peers", action="store_true", help="skip the PoseLib peers")
    sim.add_argument("--peer-trials", type=int, default=500, help="trials per noise level for the PoseLib peers")
    sim.add_argument("--scene", nargs="*", default=[], metavar="KEY=VALUE",
                     help="scene parameters, e.g. fixation_offset=0 curvature=1 (see threeview.simulation.SceneParams)")
    _add_executor_options(sim, 0, "0: the Rust core already uses every core")
    rec = _add_reconstruct_parser(sub)
    bat = sub.add_parser("batch", help="many triplets from a manifest (CSV or JSON lines), on this machine or a Dask cluster",
                         description="Reconstructs every job of MANIFEST (columns image0, image1, image2 and optionally job, "
                                     "mask, cx, cy, focal_prior, known_focal) into OUT/jobs/JOB/ with the outputs of "
                                     "`reconstruct`; OUT/summary.csv and summary.json list them. Jobs finished in OUT are "
                                     "skipped. Exit status 1 when a job failed.")
    bat.add_argument("manifest", type=Path, metavar="MANIFEST")
    bat.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    _add_executor_options(bat, None, "one per core")
    bat.add_argument("--retry-failed", action="store_true", help="also rerun the jobs that failed in an earlier run")
    bat.add_argument("--same-camera", action="store_true", help="one camera for the three images of each job")
    bat.add_argument("--max-size", type=int, default=1536, help="features on images downscaled to this size (default 1536; 0: full size)")
    bat.add_argument("--threshold", type=float, default=1.0, help="RANSAC threshold, pixels of the full image")
    bat.add_argument("--features", type=int, default=N_FEATURES, help=f"most SIFT features per image (default {N_FEATURES})")
    bat.add_argument("--contrast-threshold", type=float, default=CONTRAST_THRESHOLD, help=f"OpenCV SIFT contrast threshold (default {CONTRAST_THRESHOLD})")
    bat.add_argument("--clahe", action="store_true", help="CLAHE on the green channel (endoscopy)")
    bat.add_argument("--initialiser", choices=["robust", "paper"], default="robust", help="robust (default) or the paper's method exactly")
    _add_camera_model_option(bat)
    bat.add_argument("--no-refine", action="store_true", help="skip bundle adjustment")
    sf = _add_sfm_parser(sub)
    for command in (demo, sim, rec, sf):
        command.add_argument("--overwrite", action="store_true", help="replace an existing output folder whole")
    cal = sub.add_parser("calibrate", help="self-calibrate the cameras of a COLMAP database from its two-view geometries; "
                                           "write the focal lengths into it as priors (and k1 where its cameras' model has one)")
    cal.add_argument("database", type=Path, help="a COLMAP database.db with features, matches and two-view geometries")
    cal.add_argument("--single-camera", action="store_true",
                     help="one focal length for all images (default: one per camera of the database)")
    cal.add_argument("--triplets-per-image", type=int, default=4, help="strongest triplets kept per image (default 4; 0: all)")
    cal.add_argument("--focal-prior", type=float, help="written where the images do not determine the focal length "
                                                       "(default: the camera's own prior, e.g. its EXIF focal length, is kept)")
    cal.add_argument("--dry-run", action="store_true", help="print the focal lengths, leave the database unchanged")
    _add_executor_options(cal, 0, "0: this process, one thread per core")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "sfm":
            return _sfm(args)
        if args.command == "calibrate":
            return _calibrate(args)
        if args.command == "reconstruct":
            return _reconstruct(args)
        if args.command == "batch":
            return _batch(args)
        if args.command == "demo":
            return _demo(args)
        if args.command == "simulate":
            return _simulate(args)
    except (ThreeViewError, OSError) as exc:
        print(f"threeview: error: {exc}", file=sys.stderr)
        if getattr(args, "json", False):
            print(json.dumps({"error": str(exc), "type": type(exc).__name__, "exit_status": 2}))
        return 2
    except KeyboardInterrupt:
        print("threeview: interrupted; nothing was written", file=sys.stderr)
        return 130
    return 1


RECONSTRUCT_EPILOG = f"""examples:
  threeview reconstruct a.jpg b.jpg c.jpg -o out
  threeview reconstruct a.jpg b.jpg c.jpg -o out --same-camera --focal-prior 1200
  threeview reconstruct a.jpg b.jpg c.jpg -o out --camera-model SIMPLE_RADIAL   # a lens that bends lines
  threeview reconstruct f1.png f2.png f3.png -o out --mask mask.png --clahe --focal-prior 700   # endoscopy
  threeview reconstruct a.jpg b.jpg c.jpg -o out --overwrite --json --strict > summary.json

outputs (in --out, moved into place only when every file is written and verified):
  reconstruction.json               initial and refined cameras (cam_from_world), pairs, diagnostics, timings
  points.ply, points_initial.ply    coloured point clouds (binary PLY)
  colmap/initial, colmap/refined    COLMAP models (binary; *-text: text), pycolmap.Reconstruction("out/colmap/refined")
  matches.png, points_initial.png   inlier matches; points by source pair
  refinement.png                    initial vs refined points, reprojection error histogram
  reconstruction.html               interactive 3-D view
  two_view.png                      each pair alone (--compare-two-view)
  manifest.json                     every file with its size and SHA-256, the version, inputs and settings

exit status: 0 done, 2 error (one line on stderr, nothing written), {EXIT_UNRELIABLE} unreliable with --strict, 130 interrupted
"""


if __name__ == "__main__":
    sys.exit(main())
