"""COLMAP's side: the view graph written into a COLMAP database (cameras with the
self-calibrated focal lengths as priors, trivial rigs and frames, keypoints, descriptors,
matches, two-view geometries), pycolmap's mapping from it, and the view graph read back from
a database that COLMAP wrote (``threeview calibrate``). Pixels are converted to and from
COLMAP's convention by ``threeview.export``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InvalidInputError
from ..export import from_colmap_pixels, fundamental_to_colmap, to_colmap_pixels
from ..fundamental import fundamental_optimal
from ..pipeline import Features
from .viewgraph import MIN_INLIERS, Edge, ViewGraph

def _sift_uint8(descriptors: np.ndarray) -> np.ndarray:
    """OpenCV SIFT descriptors (float, 0-255 scale) as COLMAP stores them."""
    return np.clip(np.round(descriptors), 0, 255).astype(np.uint8)


def write_database(path: Path, graph: ViewGraph, names, camera_groups, focal_priors, principal_points) -> dict[int, int]:
    """A new COLMAP database at ``path`` (an existing file is replaced) holding one
    SIMPLE_PINHOLE camera per group of ``camera_groups`` (focal length ``focal_priors[g]``,
    flagged as a prior), the images, keypoints, descriptors, every match and the F inliers as
    UNCALIBRATED two-view geometries. Returns image index -> COLMAP image id."""
    import pycolmap

    path = Path(path)
    path.unlink(missing_ok=True)
    rec = pycolmap.Reconstruction()
    image_ids = {}
    for g, images in enumerate(camera_groups):
        w, h = graph.image_sizes[images[0]]
        cx, cy = to_colmap_pixels(principal_points[images[0]])
        cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=int(w), height=int(h), params=[float(focal_priors[g]), cx, cy], camera_id=g + 1)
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
            db.write_descriptors(image_ids[v], pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, _sift_uint8(feats.descriptors)))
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


def map_incremental(database: Path, image_dir: Path, out: Path, *, init_pair=None, refine_focal: bool = True, seed: int = 0,
                    verbose: bool = True):
    """pycolmap's incremental mapping of the database (its bundle adjustment refines the
    priors unless ``refine_focal`` is False), started from ``init_pair`` (COLMAP image ids)
    when given. Returns the largest reconstruction, or None."""
    import pycolmap

    opts = pycolmap.IncrementalPipelineOptions()
    opts.min_model_size = 3
    opts.multiple_models = False
    opts.random_seed = seed
    opts.ba_refine_focal_length = refine_focal
    opts.ba_refine_principal_point = False
    if init_pair is not None:
        opts.init_image_id1, opts.init_image_id2 = int(init_pair[0]), int(init_pair[1])
    out.mkdir(parents=True, exist_ok=True)
    level = pycolmap.logging.minloglevel
    # COLMAP's per-image INFO lines would bury the progress bars: warnings only (errors only when quiet).
    pycolmap.logging.minloglevel = max(level, 1 if verbose else 2)
    try:
        recs = pycolmap.incremental_mapping(str(database), str(image_dir), str(out), opts)
    finally:
        pycolmap.logging.minloglevel = level
    if not recs and init_pair is not None:
        # The seed pair can fail COLMAP's own initial-pair checks: let it choose.
        return map_incremental(database, image_dir, out, refine_focal=refine_focal, seed=seed, verbose=verbose)
    return max(recs.values(), key=lambda r: r.num_reg_images()) if recs else None


#: Two-view geometries of these configurations carry F inliers worth decomposing. COLMAP calls
#: a pair PLANAR_OR_PANORAMIC whenever a homography explains most of its F inliers (common for
#: scenes of a few planes); the initialiser's own parallax test decides whether the F is usable.
_USABLE = ("CALIBRATED", "UNCALIBRATED", "PLANAR", "PLANAR_OR_PANORAMIC")


def read_database(path: Path):
    """The view graph of a COLMAP database (keypoints, descriptors, matches and verified
    two-view geometries, each F re-estimated by threeview's maximum-likelihood fit on its
    inliers). Returns (graph, names, COLMAP image ids, camera groups, principal points)."""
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
        feats, sizes, pp = [], [], []
        for im in images:
            kp = from_colmap_pixels(np.asarray(db.read_keypoints(im.image_id), np.float64)[:, :2])
            desc = np.asarray(db.read_descriptors(im.image_id).data, np.float32) if db.exists_descriptors(im.image_id) else np.zeros((0, 128), np.float32)
            if len(desc) != len(kp):
                desc = np.zeros((len(kp), 128), np.float32)
            feats.append(Features(kp, desc))
            cam = cameras[im.camera_id]
            sizes.append((int(cam.width), int(cam.height)))
            pp.append(from_colmap_pixels([cam.principal_point_x, cam.principal_point_y]))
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
            a, b = feats[i].keypoints[inl[:, 0]], feats[j].keypoints[inl[:, 1]]
            F = fundamental_optimal(a, b).F
            key = lambda m: m[:, 0] * (1 << 32) + m[:, 1]  # noqa: E731
            edges[(i, j)] = Edge(i, j, F, every, np.isin(key(every), key(inl)))
        groups: dict[int, list[int]] = {}
        for k, im in enumerate(images):
            groups.setdefault(im.camera_id, []).append(k)
    finally:
        db.close()
    graph = ViewGraph(sizes, feats, edges, tried)
    return graph, [im.name for im in images], [im.image_id for im in images], groups, np.array(pp)


def write_focal_priors(path: Path, camera_ids, focal_lengths) -> None:
    """Set the focal length of each COLMAP camera and flag it as a prior."""
    import pycolmap

    db = pycolmap.Database.open(str(path))
    try:
        for cid, f in zip(camera_ids, focal_lengths):
            cam = db.read_camera(int(cid))
            params = np.asarray(cam.params, float).copy()
            params[cam.focal_length_idxs()] = f
            cam.params = params
            cam.has_prior_focal_length = True
            db.update_camera(cam)
    finally:
        db.close()
