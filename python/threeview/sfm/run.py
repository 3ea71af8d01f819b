"""``threeview sfm`` and ``threeview calibrate``: the stages in order, their timings and the
report."""

from __future__ import annotations

import os
import shutil
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError
from ..export import write_colmap
from ..lens import PERSPECTIVE_DISTORTION, mapped_model
from ..views import PAIRS, principal_points
from . import chain
from . import colmap as colmap_io
from .calibration import (DISAGREEMENT, OUTLIER_SIGMAS, PLAUSIBLE_FOCAL, CameraCalibration, FocalDrift, MappedDisagreement, MapperHold,
                          self_calibrate)
from .frames import add_between_frames, nearest_keyframes
from .inputs import ImageSet, frame_name, read_inputs
from .lenses import calibrate_lenses, lens_groups, lens_of_images
from .options import CalibrateOptions, SfmOptions, calibrate_call
from .parts import MappedPart, Part, mapping_parts
from .outputs import plot_focal_estimates, plot_zoom, write_model_outputs, write_next_tools, write_report, write_tum
from .progress import StageTimer
from .report import frame_reports, image_reports, model_folder, models_report, zoom_report
from .retrieval import EXHAUSTIVE_UP_TO
from .triplets import TripletEstimate, run_triplets, select_triplets
from .viewgraph import FeatureSettings, ViewGraph, build_view_graph
from .zoom import ZoomFit, fit_video_zoom, frame_calibrations

#: Matching window of a sequence (a video, or a folder with ``sequence``): each image with the
#: next 8 in order; for a video, the keyframes in the view graph and every frame in the mapping.
#: COLMAP's sequential matcher matches the next 10 (its default ``overlap``) for video frames;
#: 8 is near that at fewer pairs, and the overlap of the pycolmap baseline in
#: bench/eval_sfm_endoscopy.py, so both map the same frame pairs (not tuned on those frames).
VIDEO_WINDOW = 8
#: The run's features, one file per image, for the executor's workers (removed at the end).
FEATURES_DIR = ".features"
#: Tasks at a time in this process by default: the features (OpenCV) and the triplets (the Rust
#: core) release the GIL, and an initialisation leaves a core idle in its single-threaded steps.
LOCAL_THREADS = os.cpu_count() or 1
@dataclass
class SfmResult:
    names: list[str]
    graph: ViewGraph
    triplets: list[TripletEstimate]
    calibrations: list[CameraCalibration]
    camera_of: list[int]  # image -> index into calibrations
    model: object | None  # pycolmap.Reconstruction: the largest model (models[0])
    report: dict
    stage_seconds: dict[str, float] = field(default_factory=dict)
    #: Every model, largest first: one per part of the view graph (``sfm.parts``).
    models: list = field(default_factory=list)

    def _registered_images(self) -> dict:
        """Image name -> (its model, its pycolmap.Image) over every model."""
        return {im.name: (model, im) for model in self.models for im in model.images.values() if im.has_pose}

    def registered(self) -> list[bool]:
        reg = self._registered_images()
        return [n in reg for n in self.names]

    def model_of(self) -> list[int | None]:
        """Per image the index of its model in ``models``, None when it is in none."""
        index = {im.name: k for k, model in enumerate(self.models) for im in model.images.values() if im.has_pose}
        return [index.get(n) for n in self.names]

    def mapped_focal_lengths(self) -> list[float | None]:
        by = self._registered_images()
        return [float(by[n][0].cameras[by[n][1].camera_id].mean_focal_length()) if n in by else None for n in self.names]


def _local_executor():
    """The default executor: this process, ``LOCAL_THREADS`` tasks at a time."""
    from ..executor import Executor

    return Executor(workers=0, threads=LOCAL_THREADS)


def pair_selection(pairs: str, n_images: int, window: int | None) -> str:
    """The pair selection of ``build_view_graph`` that option ``pairs`` means for ``n_images``:
    "auto" retrieves for a photo set larger than ``EXHAUSTIVE_UP_TO`` and keeps a sequence's window."""
    if pairs != "auto":
        return pairs
    return "retrieval" if window is None and n_images > EXHAUSTIVE_UP_TO else "exhaustive"


def _options_report(opts: SfmOptions) -> dict:
    """The options as the report and the manifest record them (the mask: whether one was given)."""
    return {k: v for k, v in asdict(opts).items() if k != "mask"} | {"mask": opts.mask is not None}


def seed_pair(triplets: list[TripletEstimate]):
    """The seed of the incremental mapping: the two images farthest apart (in the triplet's frame)
    of the strongest reliable triplet among the pairs that COLMAP's initial-pair checks would pass
    once relaxed (either order), predicted from the triplet's points and cameras. None when no
    pair would: a seed COLMAP rejects costs its trials (1-2 s on the zoom set) before its own
    starts take over. (Preferring pairs that pass COLMAP's strict limits moved castle-P19's seed
    from a 15.9 deg pair to a weaker triplet, and its mapping from 0.120 to 0.124 deg.)"""
    good = sorted((t for t in triplets if t.reliable and t.cameras is not None and t.pair_angle_deg is not None),
                  key=lambda t: -t.strength)
    min_angle, max_forward = colmap_io.seed_pair_limits()
    for t in good:
        c = [cam.centre for cam in t.cameras]
        for (a, b), angle in sorted(zip(PAIRS, t.pair_angle_deg), key=lambda pa: -np.linalg.norm(c[pa[0][0]] - c[pa[0][1]])):
            baseline = (c[b] - c[a]) / np.linalg.norm(c[b] - c[a])
            # COLMAP's forward motion: the unit baseline along its second camera's axis.
            for first, second in ((a, b), (b, a)):
                if angle >= min_angle and abs(t.cameras[second].R[2] @ baseline) < max_forward:
                    return t.views[first], t.views[second]
    return None


def _map_with_colmap(stage: StageTimer, opts: SfmOptions, db: Path, image_dir: Path, sparse: Path, triplets, ids, calibrations, graph,
                     part: Part):
    """pycolmap's mapping of the database's images of ``part`` into ``sparse/0``, its bundle adjustment refining every focal length not
    given. When that leaves registrable images out and some cameras' focal lengths are not
    determined by the images, the mapping is redone with those held at their start (bundle
    adjustment cannot determine them either: on the endoscopy frames it drifts from 941 px to
    2400 px and registers 3 of 17): the model registering more images is kept, with the
    reason in the cameras' reports. Returns (model, COLMAP ids of the held cameras, the seed
    pair of an incremental mapping or None, whether the model grew from it). A camera whose
    prior is to be held (``hold_prior``: a zoom fit's determined focal length) is held from the
    start."""
    refine = opts.known_focal is None
    registrable = sum(graph.isolated_reason(v) is None for v in part.images)

    seed = seed_pair(triplets) if opts.mapper == "incremental" else None

    def run(folder, held):
        if opts.mapper == "global":
            return colmap_io.map_global(db, image_dir, folder, refine_focal=refine, held_cameras=held, seed=opts.seed,
                                        threads=opts.mapper_threads, image_names=part.image_names, verbose=opts.verbose), False
        return colmap_io.map_incremental(db, image_dir, folder, init_pair=None if seed is None else (ids[seed[0]], ids[seed[1]]),
                                         refine_focal=refine, held_cameras=held, registrable=registrable, seed=opts.seed,
                                         threads=opts.mapper_threads, image_names=part.image_names,
                                         verbose=opts.verbose)

    name = f"mapping (pycolmap {opts.mapper})"
    held = {g + 1 for g, c in enumerate(calibrations) if c.hold_prior} & part.cameras
    model, seeded = stage(name, run, sparse, held)
    undetermined = {g + 1 for g, c in enumerate(calibrations) if not c.determined} & part.cameras - held
    registered = 0 if model is None else model.num_reg_images()
    if not refine or not undetermined or registered >= registrable:
        return model, held, seed, seeded
    retry_dir = sparse.with_name(sparse.name + "-held")
    shutil.rmtree(retry_dir, ignore_errors=True)
    retry, retry_seeded = stage(f"{name}, undetermined focal lengths held", run, retry_dir, held | undetermined)
    if retry is None or retry.num_reg_images() <= registered:
        shutil.rmtree(retry_dir, ignore_errors=True)
        return model, held, seed, seeded
    shutil.rmtree(sparse, ignore_errors=True)
    retry_dir.rename(sparse)
    for cid in undetermined:
        calibrations[cid - 1].held_by_mapper = MapperHold(registered, registrable, retry.num_reg_images())
    return retry, held | undetermined, seed, retry_seeded


def map_images(stage: StageTimer, opts: SfmOptions, db: Path, image_dir: Path, sparse: Path, triplets, ids, calibrations, graph, *,
               part: Part, lenses=None, executor=None):
    """pycolmap's mapping of ``part`` into ``sparse/0`` (``_map_with_colmap``, ``triplets``: the
    part's); when its model still leaves registrable images
    out, the model assembled from the chained triplets (``chain.map_from_triplets``, its cameras
    held unless self-calibrated) is kept instead if it registers more. Returns (model, COLMAP ids
    of the held cameras, the seed pair or None, whether the model grew from it, and the chain's
    report or None when it was not needed: image -> why it is not registered)."""
    model, held, seed, seeded = _map_with_colmap(stage, opts, db, image_dir, sparse, triplets, ids, calibrations, graph, part)
    registrable = sum(graph.isolated_reason(v) is None for v in part.images)
    registered = 0 if model is None else model.num_reg_images()
    if registered >= registrable:
        return model, held, seed, seeded, None
    refined = {g + 1 for g, c in enumerate(calibrations) if c.determined and opts.known_focal is None} & part.cameras
    chain_dir = sparse.with_name(sparse.name + "-chain")
    chained, why = stage("model from the chained triplets", chain.map_from_triplets, graph, triplets, db, image_dir,
                         chain_dir, ids, part=None if part.image_names is None else part.images, refine_cameras=refined, lenses=lenses, inlier_px=opts.threshold,
                         executor=executor, threads=opts.mapper_threads, verbose=opts.verbose)
    report = {"registered_by_the_mapper": registered, "registered_by_the_chain": 0 if chained is None else chained.num_reg_images(),
              "kept": chained is not None and chained.num_reg_images() > registered}
    if not report["kept"]:
        shutil.rmtree(chain_dir, ignore_errors=True)
        return model, held, seed, seeded, report | {"not_registered_because": {}}
    shutil.rmtree(sparse, ignore_errors=True)
    chain_dir.rename(sparse)
    return chained, set(part.cameras) - refined, seed, False, report | {"not_registered_because": why}


def map_parts(stage: StageTimer, opts: SfmOptions, db: Path, image_dir: Path, out: Path, triplets, ids, calibrations, mapping,
              camera_groups, names, keyframe_names, *, lenses=None, executor=None, principal_point: bool = True) -> list[MappedPart]:
    """Each part of the mapping's view graph (``parts.mapping_parts``) mapped on its own
    (``map_images``), then its principal points estimated and its focal lengths flagged; the
    models largest first (by registered images) in ``out/sparse/0``, ``sparse/1``, ..., COLMAP's
    layout of several models (a part without a model last). ``camera_groups``: per camera its
    images in the mapping's graph; ``names``: the mapping's images, ``keyframe_names``: the view
    graph's (the triplets'). ``principal_point``: False keeps every camera's at its start (a
    zoom's one camera per frame: their focal lengths differ, no images share one)."""
    parts = mapping_parts(mapping, names, camera_groups)
    mapped = []
    for k, part in enumerate(parts):
        sparse = out / "sparse" if len(parts) == 1 else out / f"sparse-part{k}"
        members = set(part.images)
        own = [t for t in triplets if t.views[0] in members]  # a triplet's images are connected: one part
        model, held, seed, seeded, chain_report = map_images(stage, opts, db, image_dir, sparse, own, ids, calibrations, mapping,
                                                             part=part, lenses=lenses, executor=executor)
        seed_report = None if seed is None else {"images": [keyframe_names[v] for v in seed], "model_started_from_it": bool(seeded)}
        if model is not None and principal_point and opts.principal_point is None and opts.known_focal is None:
            model, pp_how = stage("principal point", colmap_io.estimate_principal_points, model, set(part.cameras) - held,
                                  threads=opts.mapper_threads)
            for cid, how in pp_how.items():
                calibrations[cid - 1].principal_point_source = how
        if model is not None and opts.known_focal is None:
            flag_drift(model, calibrations, held)
            flag_disagreement(model, calibrations, held)
        mapped.append(MappedPart(part, model, held, seed_report, chain_report, sparse))
    held = set().union(*(m.held for m in mapped))
    for g, c in enumerate(calibrations):
        c.mapped_focal_source = mapped_focal_source(c, opts.known_focal is not None, g + 1 in held)
    mapped.sort(key=lambda m: -m.registered)
    if len(parts) > 1:
        for k, m in enumerate(mapped):
            if m.model is not None:
                (out / "sparse").mkdir(exist_ok=True)
                (m.sparse / "0").rename(out / "sparse" / str(k))
            shutil.rmtree(m.sparse, ignore_errors=True)
    return mapped


def flag_drift(model, calibrations, held) -> None:
    """Record in a camera's ``drift`` (its statement says so) when bundle adjustment moved a
    focal length the images do not determine out of the plausible range (``PLAUSIBLE_FOCAL`` x
    the larger image side) and farther from the triplets' estimate than the self-calibration's own outlier rule
    (``OUTLIER_SIGMAS``): nothing supports the mapped value (the endoscopy video's six keyframes
    mapped alone drove it to 33,000 px for a 677 px endoscope)."""
    for g, cal in enumerate(calibrations):
        cid = g + 1
        if cal.determined or cid in held or cid not in model.cameras or not cal.focal_length or not np.isfinite(cal.rel_std or np.inf):
            continue
        cam = model.cameras[cid]
        mapped, size = float(cam.mean_focal_length()), max(cam.width, cam.height)
        z = abs(np.log(mapped / cal.focal_length)) / cal.rel_std
        if z > OUTLIER_SIGMAS and not PLAUSIBLE_FOCAL[0] <= mapped / size <= PLAUSIBLE_FOCAL[1]:
            cal.drift = FocalDrift(mapped, size, float(z))


def flag_disagreement(model, calibrations, held) -> None:
    """Take back *determined* from a camera whose focal length bundle adjustment moved further
    than its stated uncertainty allows (``OUTLIER_SIGMAS``) and by more than ``DISAGREEMENT``:
    the images' evidence disagrees with itself, so neither value is vouched for (a zoom set's
    long lens self-calibrated at a fifth of its focal length by several agreeing triplets,
    which the mapping moved back to within 1 % of the truth, issue 29)."""
    for g, cal in enumerate(calibrations):
        cid = g + 1
        if not cal.determined or cid in held or cid not in model.cameras or cal.known_focal is not None:
            continue
        mapped = float(model.cameras[cid].mean_focal_length())
        change = float(np.log(mapped / cal.focal_length))
        if abs(change) > max(DISAGREEMENT, OUTLIER_SIGMAS * cal.rel_std):
            cal.disagreement = MappedDisagreement(mapped, float(np.expm1(change)), abs(change) / cal.rel_std)
            cal.determined = False


def mapped_focal_source(cal, known: bool, held: bool) -> str:
    """What a camera's mapped focal length rests on: the model holds a number for every camera,
    and a reader must know which of them the images do not determine."""
    if known:
        return "given, held"
    if held and cal.hold_prior:
        return ("" if cal.determined else "not determined by these images: ") + f"{cal.smooth_fit}, held by the mapper"
    if held:
        return "not determined by these images: held at its start by the mapper"
    if cal.determined:
        return "self-calibrated, refined by bundle adjustment"
    if cal.disagreement is not None:
        return "self-calibrated, then moved by bundle adjustment beyond its uncertainty: not determined"
    return (f"not determined by these images: bundle adjustment refined it from the {cal.prior_source}, {cal.prior:.1f} px "
            "(what it moved to is not determined either)")


def _write_model_files(stage, out: Path, k: int, model, report: dict, images: ImageSet | None, opts: SfmOptions, sizes, names,
                       image_dir: Path, expect_colmap) -> list[Path]:
    """Model ``k``'s outputs in its folder (``model_folder``): the next tools' files, the PLY and
    HTML, and a video's TUM trajectory of its frames."""
    folder = out / model_folder(k)
    files = write_next_tools(stage, model, folder, image_dir, opts.undistort,
                             lambda relative, m: expect_colmap(str(Path(model_folder(k)) / relative), m))
    if "frames" in report:  # every frame of a video, keyframes or not (one image size)
        files += write_model_outputs(folder, model, [e["name"] for e in report["frames"]], [sizes[0]] * len(report["frames"]))
    else:
        files += write_model_outputs(folder, model, names, sizes)
    if images is not None and images.is_video:
        by = {im.name: im for im in model.images.values() if im.has_pose}
        fps = images.fps or 1.0
        keep = [e for e in report["frames"] if e["name"] in by]
        poses = [(by[e["name"]].cam_from_world().rotation.matrix(), np.asarray(by[e["name"]].cam_from_world().translation))
                 for e in keep]
        files.append(write_tum(folder / "trajectory_tum.txt", [e["frame"] / fps for e in keep], poses))
    return files


def _finish(result_parts, out: Path, images: ImageSet | None, opts: SfmOptions, stage: StageTimer, truth=None, mapping=None,
            lenses=(), *, image_dir: Path, expect_colmap, zoom: ZoomFit | None = None) -> SfmResult:
    names, graph, triplets, calibrations, camera_of, mapped = result_parts
    # A zoom's cameras include the frames between keyframes (images len(names) on).
    camera_names = list(names) + ([frame_name(f) for f in images.between] if images is not None and images.is_video else [])
    models = [m.model for m in mapped if m.model is not None]
    largest = mapped[0] if mapped else None
    sizes = graph.image_sizes
    files = []
    report = {
        "convention": "cam_from_world: X_cam = R X_world + t in the COLMAP model's frame; principal points in threeview pixels "
                      "(centre of the first pixel at 0; the COLMAP model's at 0.5)",
        "images": image_reports(names, graph, triplets, calibrations, camera_of, mapped, sizes),
        "cameras": [{"images": [camera_names[v] for v in c.images], "focal_length": c.focal_length, "rel_std": c.rel_std,
                     "determined": c.determined, "statement": c.statement, "prior_for_mapping": c.prior, "prior_source": c.prior_statement,
                     "principal_point": c.principal_point_source, "mapped_focal_length": c.mapped_focal_source,
                     "image_prior": c.image_prior, "image_prior_source": c.image_prior_source or None}
                    for c in calibrations],
        "camera_model": opts.camera_model,
        "lenses": [lens.report(names) for lens in lenses],
        "view_graph": {"pairs_matched": len(graph.tried), "edges": len(graph.edges),
                       "pairs": [{"pair": [names[i], names[j]], "matches": m, "inliers": n, "edge": (i, j) in graph.edges}
                                 for (i, j), (m, n) in sorted(graph.tried.items())]},
        "triplets": [{"images": [names[v] for v in t.views], "strength": t.strength, "focal_lengths": t.focal_lengths,
                      "focal_rel_std": t.focal_std, "reliable": t.reliable, "reasons": t.reasons, "error": t.error,
                      "pair_triangulation_angle_deg": t.pair_angle_deg} for t in triplets],
        # The largest model's (models[0]'s); every model's in "models".
        "seed_pair": None if largest is None else largest.seed_report,
        "chain": None if largest is None else largest.chain_report,
        "models": [],
        "registered": sum(model.num_reg_images() for model in models) if models else None,
        "points": sum(int(model.num_points3D()) for model in models) if models else None,
        "options": _options_report(opts),
    }
    if images is not None and images.is_video:
        report["frames"] = frame_reports(images, names, mapped, mapping or graph)
        report["frames_registered"] = sum(e["registered"] for e in report["frames"])
    report["models"] = models_report(mapped, [e["name"] for e in report.get("frames", report["images"])])
    chain_reasons = {name: why for m in mapped for name, why in ((m.chain_report or {}).get("not_registered_because") or {}).items()}
    for entry in report["images"] + report.get("frames", []):  # the chain's reasons replace "the mapper did not register it"
        if not entry["registered"] and entry["name"] in chain_reasons:
            entry["not_registered_because"] = chain_reasons[entry["name"]]
    for k, model in enumerate(models):
        files += _write_model_files(stage, out, k, model, report, images, opts, sizes, names, image_dir, expect_colmap)
    # A zoom's frames between keyframes have no estimates of their own: in focal_zoom.png.
    files.append(plot_focal_estimates(out / "focal_estimates.png", names, calibrations[:len(names)], truth))
    if zoom is not None:
        report["zoom"] = zoom_report(zoom, images, calibrations, mapped, camera_names)
        files.append(plot_zoom(out / "focal_zoom.png", zoom, report["zoom"]))
    report["stage_seconds"] = stage.seconds
    files.append(write_report(out / "report.json", report))
    report["files"] = [str(f) for f in files]
    return SfmResult(names, graph, triplets, calibrations, camera_of, models[0] if models else None, report, stage.seconds, models)


def sfm(source, out, options: SfmOptions | None = None, *, truth_focal=None, executor=None, overwrite: bool = False) -> SfmResult:
    """Images (folder, glob, list of files, a video file, or an ``ImageSet``) -> view graph ->
    triplet initialisations -> self-calibrated cameras -> COLMAP database and pycolmap's
    incremental mapping -> outputs in ``out`` (see the README). The per-image features and the
    per-triplet initialisations run on ``executor`` (a :class:`threeview.executor.Executor`,
    default this process with one thread per core; a cluster's workers must see the images and
    ``out``'s parent folder at the same paths).
    ``out`` is written all at once (``outputs.OutputFolder``): the run builds it in a folder
    beside it, which is verified and renamed into place when complete; a failed run leaves
    nothing. An existing non-empty ``out`` is refused unless ``overwrite``, which replaces it
    whole. ``truth_focal`` (pixels per image) only adds the truth to the focal-estimate plot."""
    from ..outputs import OutputFolder

    opts = options or SfmOptions()
    executor = executor or _local_executor()
    out = Path(out)
    say = (lambda message: print(f"threeview sfm: {message}", file=sys.stderr, flush=True)) if opts.verbose else None
    inputs = [source] if isinstance(source, (str, Path)) else list(source) if isinstance(source, (list, tuple)) else []
    with OutputFolder(out, overwrite=overwrite, command="sfm", inputs=inputs, settings=_options_report(opts), progress=say) as folder:
        work = folder.path
        result = _run(source, work, opts, executor, truth_focal, folder.expect_colmap)
        folder.commit()
    # What the result refers to inside the run's folder, at its place.
    result.report["files"] = [str(out / Path(f).relative_to(work)) for f in result.report["files"]]
    if isinstance(result.graph.features, colmap_io.DatabaseFeatures):
        result.graph.features.path = out / result.graph.features.path.relative_to(work)
    return result


def _run(source, out: Path, opts: SfmOptions, executor, truth_focal, expect_colmap) -> SfmResult:
    """The stages of :func:`sfm`, writing into ``out`` (the folder being built); ``expect_colmap``:
    called with the COLMAP model written (``OutputFolder.expect_colmap``)."""
    stage = StageTimer(opts.verbose)
    say = (lambda message: print(f"threeview sfm: {message}", file=sys.stderr, flush=True)) if opts.verbose else None
    # A video's frames are streamed into OUT/images/, where the feature tasks and the mapper read them.
    images = source if isinstance(source, ImageSet) else stage("read images", read_inputs, source, step=opts.step,
                                                               keyframes=opts.keyframes, mask=opts.mask, frames_dir=out / "images",
                                                               exif=opts.use_exif)
    camera = opts.camera or ("single" if images.is_video else "per-image")
    window = opts.window if opts.window is not None else (VIDEO_WINDOW if images.is_video or opts.sequence else None)
    if opts.mask is not None and any(opts.mask.shape[:2] != (h, w) for w, h in images.sizes):
        raise InvalidInputError(f"invalid mask: {opts.mask.shape[1]}x{opts.mask.shape[0]} does not match the images", "mask")
    if camera == "zoom" and not images.is_video:
        raise InvalidInputError("invalid camera: 'zoom' needs a video (its frames in time order)", "camera")
    if camera in ("single", "zoom") and len(set(images.sizes)) != 1:
        raise InvalidInputError(f"invalid camera: {camera!r} needs images of one size", "camera")
    image_dir = images.folder
    if image_dir is None:  # arrays: written for the feature tasks and the mapper
        import cv2

        image_dir = out / "images"
        image_dir.mkdir(exist_ok=True)
        for name, img in zip(images.names, images.images):
            if not cv2.imwrite(str(image_dir / name), img):
                raise OSError(f"cannot write {image_dir / name}")
    features = FeatureSettings(n_features=opts.n_features, contrast_threshold=opts.contrast_threshold, max_size=opts.max_size,
                               clahe=opts.clahe)
    # The features live in OUT/.features until the database holds them (FeatureStore reads them
    # a window at a time); afterwards the graphs read them from the database.
    try:
        graph = stage("view graph", build_view_graph, [image_dir / n for n in images.names],
                      images.sizes, out / FEATURES_DIR, mask=opts.mask, settings=features,
                      executor=executor, window=window, pairs=pair_selection(opts.pairs, len(images.names), window),
                      threshold=opts.threshold, seed=opts.seed, verbose=opts.verbose)
        sizes = graph.image_sizes
        pp = principal_points(sizes, opts.principal_point)
        lens_sets = [list(range(len(sizes)))] if camera == "single" else lens_groups(sizes, images.exif_focal if opts.use_exif else None)
        lenses = stage("lens distortion", calibrate_lenses, graph, lens_sets, pp, [opts.camera_model] * len(lens_sets))
        lens_of = lens_of_images(lenses, len(sizes))
        selected = select_triplets(graph, opts.per_image)
        removed = [lens.estimate if lens is not None and lens.applied else None for lens in lens_of]

        def calibrated(camera: str, label: str = ""):
            """The triplets and the self-calibration of ``camera`` ("single", else one camera per image)."""
            single = camera == "single"
            triplets = stage("triplets" + label, run_triplets, graph, selected, pp, focal_mode="equal-project" if single else "free",
                             inlier_px=opts.threshold, executor=executor, verbose=opts.verbose, lenses=removed)
            calibrations = stage("self-calibration" + label, self_calibrate, triplets, sizes,
                                 groups=[list(range(len(sizes)))] if single else None, focal_prior=opts.focal_prior,
                                 shared_in_triplets=single, image_priors=images.exif_focal if opts.use_exif else None,
                                 lens_doubts=[None if lens is None else lens.doubt for lens in lens_of])
            return triplets, calibrations

        triplets, calibrations = calibrated(camera)
        zoom = None
        if camera == "zoom":
            # The keyframes calibrated one camera each are the zoom's evidence; without a zoom the
            # video is one camera, and its triplets are redone sharing one focal length, as
            # ``--camera single`` has them.
            zoom = stage("zoom fit", fit_video_zoom, calibrations, images.frame_indices, images.between)
            if say is not None:
                say(zoom.statement() + ("" if zoom.zooms else ": mapped as --camera single"))
            if not zoom.zooms:
                camera = "single"
                triplets, calibrations = calibrated(camera, ", one camera")
        camera_of = [0] * len(sizes) if camera == "single" else list(range(len(sizes)))
        if opts.known_focal is not None:
            for c in calibrations:
                c.prior, c.prior_source, c.known_focal = float(opts.known_focal), "known (given), held", float(opts.known_focal)
        model, mapping, names = None, graph, list(images.names)
        if graph.edges and images.between:
            mapping = stage("frames between keyframes", add_between_frames, graph, images, features, window=window, mask=opts.mask,
                            threshold=opts.threshold, seed=opts.seed, executor=executor, verbose=opts.verbose)
            names += [frame_name(f) for f in images.between]
        db = out / "database.db"
        if graph.edges:
            # Each frame between keyframes takes the camera (and the lens) of its nearest keyframe;
            # of a zoom, a camera of its own.
            key_of = {f: v for v, f in enumerate(images.frame_indices)}
            nearest = [key_of[nearest_keyframes(f, images.frame_indices)[0]] for f in images.between]
            if camera == "zoom":
                calibrations = frame_calibrations(zoom, calibrations, images.frame_indices, images.between, graph.n_images)
                groups = [c.images for c in calibrations]
            else:
                groups = [c.images + [graph.n_images + k for k, v in enumerate(nearest) if v in c.images] for c in calibrations]
            lens_image = [v if v < graph.n_images else nearest[v - graph.n_images] for v in (c.images[0] for c in calibrations)]
            # A lens's distortion starts the mapper's radial term where the triplets had it removed.
            radial = [0.0 if lens_of[v] is None else lens_of[v].k1(c.prior) for v, c in zip(lens_image, calibrations)]
            ids = stage("COLMAP database", colmap_io.write_database, db, mapping, names, groups, [c.prior for c in calibrations],
                        principal_points(mapping.image_sizes, opts.principal_point),
                        [mapped_model(opts.camera_model, lens_of[v]) for v in lens_image], radial)
            graph.features = colmap_io.DatabaseFeatures(db, [ids[v] for v in range(graph.n_images)])
            mapping.features = colmap_io.DatabaseFeatures(db, [ids[v] for v in range(mapping.n_images)])
            graph.feature_files = mapping.feature_files = None
        else:  # no database to read them from afterwards (and no model): kept in memory
            graph.features, graph.feature_files = list(graph.features), None
    finally:
        shutil.rmtree(out / FEATURES_DIR, ignore_errors=True)
    mapped: list[MappedPart] = []
    if graph.edges:
        for c in calibrations:
            c.principal_point_source = "given, held" if opts.principal_point is not None else "the image centre, held"
        mapped = map_parts(stage, opts, db, image_dir, out, triplets, ids, calibrations, mapping, groups, names, images.names,
                           lenses=removed, executor=executor, principal_point=camera != "zoom")
        for k, m in enumerate(mapped):
            if m.model is not None:
                write_colmap(m.model, out / model_folder(k) / "colmap")
                expect_colmap(str(Path(model_folder(k)) / "colmap"), m.model)
    return _finish((images.names, graph, triplets, calibrations, camera_of, mapped), out, images, opts, stage, truth_focal, mapping,
                   lenses, image_dir=image_dir, expect_colmap=expect_colmap, zoom=zoom)


def calibrate(database, options: CalibrateOptions | None = None, *, executor=None, **option_values):
    """``threeview calibrate``: the view graph of a COLMAP database -> each lens's distortion
    -> triplet initialisations -> one self-calibrated focal length per camera of the database
    (``single_camera``: one for all of them) -> written into its cameras as priors (``write``).
    A lens is the images of one size, one prior focal length and one camera model (as ``sfm``'s:
    a database of one camera per image has no pair inside a camera); its distortion is removed
    from the keypoints the triplets see where the cameras' model has a radial term, and a
    camera whose model's radial term is a perspective one (``lens.PERSPECTIVE_DISTORTION``) gets
    its first term, k1 for the written focal length, beside the prior; a pinhole model on a
    distorting lens leaves its focal lengths biased, never determined (docs/lens.md). The
    cameras' models are never changed. ``options``: a
    :class:`~threeview.sfm.options.CalibrateOptions`, whose fields may also be given as keywords
    (they replace those of ``options``). A camera that the images
    do not determine keeps the prior the database already has (COLMAP's EXIF focal length),
    else gets the user's ``focal_prior`` or its start value. Every written focal length is
    flagged as a prior, as ``sfm``'s database does (docs/sfm.md says why). The database is
    changed in place, its contract, only once every triplet and the self-calibration are done
    (nothing before: a failed run leaves it as it was). The triplets run on
    ``executor`` (default: this process, one thread per core); for a cluster's workers the
    database's features are written beside it for the run. Returns (calibrations, triplets,
    image names, COLMAP camera ids, lenses)."""
    opts = calibrate_call(options, option_values)
    graph, names, _, groups, pp, db_priors, models = colmap_io.read_database(Path(database))
    camera_ids = list(groups)
    single = opts.single_camera or len(camera_ids) == 1
    group_list = [list(range(len(names)))] if single else [groups[c] for c in camera_ids]
    sizes = graph.image_sizes
    lens_sets = ([list(range(len(names)))] if single and len(set(zip(map(tuple, sizes), models))) == 1
                 else lens_groups(sizes, db_priors, models))
    lenses = calibrate_lenses(graph, lens_sets, pp, [models[g[0]] for g in lens_sets])
    lens_of = lens_of_images(lenses, len(names))
    triplets = run_triplets(graph, select_triplets(graph, opts.per_image), pp, inlier_px=opts.threshold, verbose=opts.verbose,
                            focal_mode="equal-project" if single else "free", executor=executor or _local_executor(),
                            feature_folder=Path(database).resolve().parent,
                            lenses=[lens.estimate if lens.applied else None for lens in lens_of])
    cals = self_calibrate(triplets, sizes, groups=group_list, focal_prior=opts.focal_prior, shared_in_triplets=single,
                          image_priors=db_priors, image_prior_source="database's prior focal length",
                          lens_doubts=[lens.doubt for lens in lens_of])
    if opts.write:
        priors = [cals[0].prior] * len(camera_ids) if single else [c.prior for c in cals]
        # The radial term that goes with the written focal length, where the lens was estimated
        # (0 for one treated as a pinhole) and the camera's model has a perspective one.
        radial = [lens_of[groups[c][0]].k1(f) if lens_of[groups[c][0]].estimate is not None and models[groups[c][0]] in
                  PERSPECTIVE_DISTORTION else None for c, f in zip(camera_ids, priors)]
        colmap_io.write_focal_priors(Path(database), camera_ids, priors, radial)
    return cals, triplets, names, camera_ids, lenses
