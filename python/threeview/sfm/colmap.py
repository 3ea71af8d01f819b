"""COLMAP's side: the view graph written into a COLMAP database (cameras with the
self-calibrated focal lengths as priors, trivial rigs and frames, keypoints, descriptors,
matches, two-view geometries), pycolmap's mapping from it, and the view graph read back from
a database that COLMAP wrote (``threeview calibrate``). Pixels are converted to and from
COLMAP's convention by ``threeview.export``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError
from ..export import from_colmap_pixels, fundamental_to_colmap, pycolmap_log_level, sift_uint8, to_colmap_pixels
from ..features import Features
from ..fundamental import fundamental_optimal
from ..lens import colmap_params
from .viewgraph import MIN_INLIERS, Edge, ViewGraph

def write_database(path: Path, graph: ViewGraph, names, camera_groups, focal_priors, principal_points,
                   camera_model="SIMPLE_PINHOLE", radial=None) -> dict[int, int]:
    """A new COLMAP database at ``path`` (an existing file is replaced) holding one camera of
    ``camera_model`` (one name, or one per group) per group of ``camera_groups`` (focal length ``focal_priors[g]``, flagged as
    a prior, an undetermined start too: docs/sfm.md; first radial term ``radial[g]``, default
    0, ``lens.colmap_params``), the images, keypoints, descriptors, every match and the F inliers as
    UNCALIBRATED two-view geometries. Returns image index -> COLMAP image id."""
    import pycolmap

    path = Path(path)
    path.unlink(missing_ok=True)
    rec = pycolmap.Reconstruction()
    image_ids = {}
    for g, images in enumerate(camera_groups):
        w, h = graph.image_sizes[images[0]]
        model = camera_model if isinstance(camera_model, str) else camera_model[g]
        params = colmap_params(model, focal_priors[g], to_colmap_pixels(principal_points[images[0]]),
                               0.0 if radial is None else radial[g])
        cam = pycolmap.Camera(model=model, width=int(w), height=int(h), params=params, camera_id=g + 1)
        cam.has_prior_focal_length = True
        rec.add_camera_with_trivial_rig(cam)
        for v in images:
            image_ids[v] = v + 1
            rec.add_image_with_trivial_frame(pycolmap.Image(name=str(names[v]), camera_id=g + 1, image_id=v + 1))
    db = pycolmap.Database.open(str(path))
    try:
        for cam in rec.cameras.values():
            db.write_camera(cam, use_camera_id=True)
        for rig in rec.rigs.values():
            db.write_rig(rig, use_rig_id=True)
        for frame in rec.frames.values():
            db.write_frame(frame, use_frame_id=True)
        for image in rec.images.values():
            db.write_image(image, use_image_id=True)
        for v, feats in enumerate(graph.features):
            db.write_keypoints(image_ids[v], to_colmap_pixels(feats.keypoints).astype(np.float32))
            db.write_descriptors(image_ids[v], pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, sift_uint8(feats.descriptors)))
        for (i, j), edge in graph.edges.items():
            db.write_matches(image_ids[i], image_ids[j], edge.matches.astype(np.uint32))
            tvg = pycolmap.TwoViewGeometry()
            tvg.config = pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED
            tvg.F = fundamental_to_colmap(edge.F)
            tvg.inlier_matches = edge.inlier_matches.astype(np.uint32)
            db.write_two_view_geometry(image_ids[i], image_ids[j], tvg)
    finally:
        db.close()
    return image_ids


class DatabaseFeatures(Sequence):
    """Each image's features as a COLMAP database holds them, read when asked for (threeview
    pixels; keypoints rounded to float32 as COLMAP stores them, descriptors as bytes; zeros for
    an image whose descriptors are missing or do not match its keypoints): a run's features once
    its own files are gone, and a database's for ``calibrate`` (which so holds one image's
    descriptors at a time, not every image's)."""

    def __init__(self, path: Path, image_ids):
        self.path, self.image_ids = Path(path), [int(i) for i in image_ids]

    def __len__(self) -> int:
        return len(self.image_ids)

    def __getitem__(self, v):
        if isinstance(v, slice):
            return [self[k] for k in range(*v.indices(len(self)))]
        import pycolmap

        image_id = self.image_ids[v]
        db = pycolmap.Database.open(str(self.path))
        try:
            keypoints = from_colmap_pixels(np.asarray(db.read_keypoints(image_id), np.float64)[:, :2])
            descriptors = np.asarray(db.read_descriptors(image_id).data, np.uint8) if db.exists_descriptors(image_id) else None
        finally:
            db.close()
        if descriptors is None or len(descriptors) != len(keypoints):
            descriptors = np.zeros((len(keypoints), 128), np.uint8)
        return Features(keypoints, descriptors)


#: Initialisations COLMAP tries from the seed pair before the mapping falls back to its own starts.
SEEDED_INIT_TRIALS = 10

#: Times COLMAP's incremental mapping halves its initial pair's minimum inlier count and then its
#: minimum triangulation angle before it gives up (each, in turn: IncrementalPipeline::Run).
INIT_RELAXATIONS = 2


def seed_pair_limits() -> tuple[float, float]:
    """The limits of COLMAP's initial-pair checks that its relaxations reach from its defaults:
    (smallest median triangulation angle of the pair's points in degrees, largest forward
    motion, the unit baseline's component along the second camera's axis, excluded)."""
    import pycolmap

    mapper = pycolmap.IncrementalPipelineOptions().mapper
    return mapper.init_min_tri_angle / 2**INIT_RELAXATIONS, mapper.init_max_forward_motion


def map_incremental(database: Path, image_dir: Path, out: Path, *, init_pair=None, refine_focal: bool = True, held_cameras=(),
                    registrable: int | None = None, seed: int = 0, threads: int = 0, image_names=None, verbose: bool = True):
    """pycolmap's incremental mapping of the database (its bundle adjustment refines the
    priors unless ``refine_focal`` is False; the cameras ``held_cameras`` (COLMAP ids) are held
    either way), started from ``init_pair`` (COLMAP image ids) when given. When that pair fails
    COLMAP's initial-pair checks, or its model registers fewer than ``registrable`` images,
    COLMAP chooses its own starts, a new model wherever one stalls (its default
    ``multiple_models``): a start can stall after two images (on the endoscopy frames with an
    undetermined focal length held, at some values and not at others a few px away, docs/sfm.md).
    ``threads``: COLMAP's threads (0: every core; 1: the same model from run to run, see
    ``SfmOptions.mapper_threads``). ``image_names``: the images to map (None: all of the
    database's; a part of the view graph, ``sfm.parts``). Returns (the largest reconstruction or
    None, whether it is the one started from ``init_pair``); its files are in ``out/0``."""
    import shutil

    import pycolmap

    def mapped(folder, pair):
        opts = pycolmap.IncrementalPipelineOptions()
        opts.min_model_size = 3
        opts.multiple_models = pair is None
        opts.random_seed = seed
        opts.num_threads = threads or -1
        opts.ba_refine_focal_length = refine_focal
        opts.ba_refine_principal_point = False
        opts.constant_cameras = set(held_cameras)
        if image_names is not None:
            opts.image_names = list(image_names)
        if pair is not None:
            opts.init_image_id1, opts.init_image_id2 = int(pair[0]), int(pair[1])
            # COLMAP retries a given pair that fails its checks init_num_trials times (200:
            # 17 s on the 32-view zoom set before COLMAP's own starts took over); a few
            # trials cover its RANSAC's chance failures.
            opts.init_num_trials = SEEDED_INIT_TRIALS
        folder.mkdir(parents=True, exist_ok=True)
        # COLMAP's per-image INFO lines would bury the progress bars: warnings only (errors only when quiet).
        with pycolmap_log_level(1 if verbose else 2):
            recs = pycolmap.incremental_mapping(str(database), str(image_dir), str(folder), opts)
        return max(recs.items(), key=lambda kr: kr[1].num_reg_images()) if recs else (None, None)

    out = Path(out)
    key, model = mapped(out, init_pair) if init_pair is not None else (None, None)
    if model is not None and (registrable is None or model.num_reg_images() >= registrable):
        return model, True
    seeded = model is not None
    starts = out.parent / (out.name + "-starts")
    shutil.rmtree(starts, ignore_errors=True)
    other_key, other = mapped(starts, None)
    if other is not None and (model is None or other.num_reg_images() > model.num_reg_images()):
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        (starts / str(other_key)).rename(out / "0")
        key, model, seeded = 0, other, False
    shutil.rmtree(starts, ignore_errors=True)
    if key not in (None, 0):
        (out / str(key)).rename(out / "0")
    return model, seeded


def map_global(database: Path, image_dir: Path, out: Path, *, refine_focal: bool = True, held_cameras=(), seed: int = 0,
               threads: int = 0, image_names=None, verbose: bool = True):
    """pycolmap's global mapping (GLOMAP: rotation averaging, global positioning, bundle
    adjustment) of the database, from its two-view geometries decomposed with the cameras'
    priors; its bundle adjustment refines the focal lengths unless ``refine_focal`` is False or
    some cameras are to be held (``held_cameras``: it cannot hold only some); ``image_names`` as
    for ``map_incremental``. Returns the largest reconstruction, or None."""
    import pycolmap

    opts = pycolmap.GlobalPipelineOptions()
    opts.min_model_size = 3
    opts.multiple_models = False
    opts.random_seed = seed
    opts.num_threads = threads or -1
    opts.mapper.bundle_adjustment.refine_focal_length = refine_focal and not held_cameras
    opts.mapper.bundle_adjustment.refine_principal_point = False
    if image_names is not None:
        opts.image_names = list(image_names)
    out.mkdir(parents=True, exist_ok=True)
    with pycolmap_log_level(1 if verbose else 2):
        recs = pycolmap.global_mapping(str(database), str(image_dir), str(out), opts)
    return max(recs.values(), key=lambda r: r.num_reg_images()) if recs else None


#: Fewest registered images of one size whose (shared) principal point the final bundle
#: adjustment estimates.
MIN_IMAGES_FOR_PRINCIPAL_POINT = 6
#: Images of one size whose mapped focal lengths are within this (relative) of their median
#: look like one camera; when they are at least ``SAME_CAMERA_SHARE`` of the images of that
#: size, their principal point is estimated as that of one shared camera, and given to all. Freed per image,
#: it trades with the focal length and rotation (fountain-P11: 9 px from the truth on median,
#: a 6-view rendered zoom set: 8 px from its true centre; docs/sfm.md), so otherwise it is held.
SAME_FOCAL = 0.01
SAME_CAMERA_SHARE = 0.75
#: An estimated principal point farther than this from the image centre (x the larger image
#: side) is not credible: the centre is kept.
MAX_PRINCIPAL_POINT_SHIFT = 0.1


def bundle_adjust(model, camera_ids, *, refine_principal_point: bool, threads: int = 0) -> bool:
    """One global bundle adjustment of ``model`` in place, the focal lengths of ``camera_ids``
    refined (and their principal points with ``refine_principal_point``), every other camera
    held, on ``threads`` (0: every core). Returns whether Ceres found a usable solution."""
    import pycolmap

    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = True
    opts.refine_principal_point = refine_principal_point
    opts.refine_extra_params = True
    opts.ceres.solver_options.num_threads = threads or -1
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in model.reg_image_ids():
        config.add_image(image_id)
    for cid in model.cameras:
        if cid not in camera_ids:
            config.set_constant_cam_intrinsics(cid)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    return pycolmap.create_default_bundle_adjuster(opts, config, model).solve().is_solution_usable()


def _one_camera_principal_point(model, camera_ids, threads: int = 0):
    """The principal point a bundle adjustment gives the registered images of ``camera_ids``
    (one image size) when they share one camera (their median focal length to start)."""
    import pycolmap

    first = model.cameras[camera_ids[0]]
    one = pycolmap.Reconstruction()
    params = np.median([model.cameras[c].params for c in camera_ids], axis=0)
    one.add_camera_with_trivial_rig(pycolmap.Camera(model=first.model, width=first.width, height=first.height, params=params,
                                                    camera_id=1))
    kept = [i for i in model.reg_image_ids() if model.image(i).camera_id in camera_ids]
    for i in kept:
        im = model.image(i)
        one.add_image_with_trivial_frame(pycolmap.Image(name=im.name, keypoints=np.array([p.xy for p in im.points2D]).reshape(-1, 2),
                                                        camera_id=1, image_id=i), im.cam_from_world())
    for point in model.points3D.values():
        track = [el for el in point.track.elements if el.image_id in set(kept)]
        if len(track) >= 2:
            one.add_point3D(point.xyz, pycolmap.Track(track), point.color)
    if not bundle_adjust(one, {1}, refine_principal_point=True, threads=threads):
        return None
    return np.array([one.cameras[1].principal_point_x, one.cameras[1].principal_point_y])


def estimate_principal_points(model, camera_ids, threads: int = 0):
    """The principal point of the cameras ``camera_ids`` (COLMAP ids) estimated by a final
    global bundle adjustment, one shared by all the registered images of one size, when at
    least ``MIN_IMAGES_FOR_PRINCIPAL_POINT`` of them, and ``SAME_CAMERA_SHARE`` of them, have
    focal lengths alike (``SAME_FOCAL``): those adjusted as one camera; then held while the
    focal lengths, poses and points are refined again. Returns (the refined copy of the model, or
    ``model`` itself when nothing was estimated; camera id -> how its principal point was set)."""
    images_of: dict[int, int] = {}
    for image_id in model.reg_image_ids():
        cid = model.image(image_id).camera_id
        if cid in camera_ids:
            images_of[cid] = images_of.get(cid, 0) + 1
    by_size: dict[tuple[int, int], list[int]] = {}
    for cid in images_of:
        by_size.setdefault((model.cameras[cid].width, model.cameras[cid].height), []).append(cid)
    how = {}
    shared_model, estimated = type(model)(model), set()
    for (w, h), cids in by_size.items():
        n = sum(images_of[c] for c in cids)
        median = np.median([model.cameras[c].mean_focal_length() for c in cids])
        alike = [c for c in cids if abs(model.cameras[c].mean_focal_length() / median - 1) <= SAME_FOCAL]
        n_alike = sum(images_of[c] for c in alike)
        shared = None
        if n < MIN_IMAGES_FOR_PRINCIPAL_POINT:
            why = f"fewer than {MIN_IMAGES_FOR_PRINCIPAL_POINT} registered images of its size"
        elif n_alike < max(MIN_IMAGES_FOR_PRINCIPAL_POINT, SAME_CAMERA_SHARE * n):
            why = (f"only {n_alike} of the {n} images of its size have focal lengths within {SAME_FOCAL:.0%} of their median: "
                   "one principal point each is not pinned down")
        else:
            shared = _one_camera_principal_point(model, alike, threads)
            why = "the bundle adjustment freeing it failed"
        if shared is not None:
            shift = float(np.linalg.norm(shared - np.median([[model.cameras[c].principal_point_x, model.cameras[c].principal_point_y]
                                                             for c in cids], axis=0)))
            if shift > MAX_PRINCIPAL_POINT_SHIFT * max(w, h):
                shared, why = None, f"the estimate moved {shift:.0f} px: not credible"
        if shared is None:
            how |= {c: f"held at the start ({why})" for c in cids}
            continue
        for c in cids:
            shared_model.cameras[c].principal_point_x, shared_model.cameras[c].principal_point_y = shared
        estimated |= set(cids)
        how |= {c: f"estimated by the final bundle adjustment as one camera's from the {n_alike} of {n} registered images of "
                   f"{w} x {h} with focal lengths alike, shared by all {n}" for c in cids}
    if not estimated:
        return model, how
    if not bundle_adjust(shared_model, estimated, refine_principal_point=False, threads=threads):
        return model, how | {c: "held at the start (the bundle adjustment with the shared estimate failed)" for c in estimated}
    shared_model.update_point_3d_errors()  # the points' stored errors, as the written model reports them
    return shared_model, how


#: Two-view geometries of these configurations carry F inliers worth decomposing. COLMAP calls
#: a pair PLANAR_OR_PANORAMIC whenever a homography explains most of its F inliers (common for
#: scenes of a few planes); the initialiser's own parallax test decides whether the F is usable.
_USABLE = ("CALIBRATED", "UNCALIBRATED", "PLANAR", "PLANAR_OR_PANORAMIC")


def read_database(path: Path):
    """The view graph of a COLMAP database (matches and verified two-view geometries, each F
    re-estimated by threeview's maximum-likelihood fit on its inliers; the features read from
    the database when asked for, ``DatabaseFeatures``). Returns (graph, names, COLMAP image ids, camera groups, principal points,
    per image its camera's focal length where the database flags it as a prior, e.g. from EXIF,
    else None, and per image its camera's model name)."""
    import pycolmap

    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"invalid database {path}: no such file", "database")
    try:
        db = pycolmap.Database.open(str(path))
    except Exception as exc:  # noqa: BLE001 -- pycolmap raises plain RuntimeErrors
        raise InvalidInputError(f"invalid database {path}: pycolmap cannot open it ({exc})", "database") from None
    try:
        images = sorted(db.read_all_images(), key=lambda im: im.image_id)
        if len(images) < 3:
            raise InvalidInputError(f"invalid database {path}: {len(images)} images, at least 3 are needed", "database")
        cameras = {c.camera_id: c for c in db.read_all_cameras()}
        index = {im.image_id: k for k, im in enumerate(images)}
        keypoints, sizes, pp, priors, models = [], [], [], [], []
        for im in images:
            keypoints.append(from_colmap_pixels(np.asarray(db.read_keypoints(im.image_id), np.float64)[:, :2]))
            cam = cameras[im.camera_id]
            sizes.append((int(cam.width), int(cam.height)))
            pp.append(from_colmap_pixels([cam.principal_point_x, cam.principal_point_y]))
            priors.append(float(np.asarray(cam.params)[cam.focal_length_idxs()].mean()) if cam.has_prior_focal_length else None)
            models.append(cam.model.name)
        pair_ids, all_matches = db.read_all_matches()
        matches = {int(p): np.asarray(m, np.int64) for p, m in zip(pair_ids, all_matches)}
        edges, tried = {}, {}
        for pid, tvg in zip(*db.read_two_view_geometries()):
            id1, id2 = pycolmap.pair_id_to_image_pair(pid)
            if id1 not in index or id2 not in index:
                continue
            i, j = index[id1], index[id2]
            inl = np.asarray(tvg.inlier_matches, np.int64).reshape(-1, 2)
            every = matches.get(int(pid), inl)
            tried[(i, j)] = (len(every), len(inl))
            if pycolmap.TwoViewGeometryConfiguration(tvg.config).name not in _USABLE or len(inl) < MIN_INLIERS:
                continue
            a, b = keypoints[i][inl[:, 0]], keypoints[j][inl[:, 1]]
            F = fundamental_optimal(a, b).F
            key = lambda m: m[:, 0] * (1 << 32) + m[:, 1]  # noqa: E731
            edges[(i, j)] = Edge(i, j, F, every, np.isin(key(every), key(inl)))
        groups: dict[int, list[int]] = {}
        for k, im in enumerate(images):
            groups.setdefault(im.camera_id, []).append(k)
    finally:
        db.close()
    graph = ViewGraph(sizes, DatabaseFeatures(path, [im.image_id for im in images]), edges, tried)
    return graph, [im.name for im in images], [im.image_id for im in images], groups, np.array(pp), priors, models


def write_focal_priors(path: Path, camera_ids, focal_lengths, radial=None) -> None:
    """Set the focal length of each COLMAP camera and flag it as a prior; ``radial``: per camera
    its first radial term (its first extra parameter, k1 of a perspective model), None to leave
    it. The cameras' models are never changed."""
    import pycolmap

    radial = [None] * len(camera_ids) if radial is None else radial
    db = pycolmap.Database.open(str(path))
    try:
        for cid, f, k1 in zip(camera_ids, focal_lengths, radial):
            cam = db.read_camera(int(cid))
            params = np.asarray(cam.params, float).copy()
            params[cam.focal_length_idxs()] = f
            if k1 is not None:
                params[cam.extra_params_idxs()[0]] = k1
            cam.params = params
            cam.has_prior_focal_length = True
            db.update_camera(cam)
    finally:
        db.close()
