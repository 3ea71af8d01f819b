"""The model assembled from the triplets, where COLMAP's incremental mapping registers fewer
images than the view graph connects (issue 30): forward motion along the view and small
triangulation angles (an endoscope) fail COLMAP's initial-pair checks and starve its image
registration, while the three-view initialisations of the same images hold.

The triplets are initialised again with the focal lengths the mapper holds (the given ones, or
the calibration's start), so that their poses are those of the cameras the model has. The
strongest one starts the chain; each next triplet sharing two images with it brings its third
image: its frame is mapped onto the chain's by the similarity that the two shared cameras fix
(their rotations, and the ratio of their baselines, which the initialiser has from the triplet's
three-view tracks). pycolmap then triangulates the database's matches from these poses, bundle-
adjusts everything (the held cameras held), and registers every other image by absolute pose on
those points (``pycolmap.estimate_and_refine_absolute_pose``), triangulating and adjusting again
after each round. An image that nothing registers is reported with the reason."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from ..export import from_colmap_pixels, pycolmap_log_level
from .triplets import run_triplets

#: Fewest absolute-pose inliers that register an image (COLMAP's ``abs_pose_min_num_inliers``).
MIN_POSE_INLIERS = 30
#: Largest reprojection error (pixels) of a kept observation after bundle adjustment
#: (COLMAP's ``filter_max_reproj_error``).
MAX_REPROJ_PX = 4.0
#: Smallest triangulation angle (degrees) of a kept point. COLMAP's 1.5 deg drops most points
#: of an endoscope's consecutive frames, whose rays meet at less; the poses of the chain come
#: from the triplets, not from these points, so narrower ones still pin down registration.
MIN_TRI_ANGLE_DEG = 0.5
#: Times the points are triangulated anew and bundle-adjusted with every pose after the chain
#: and after each round of absolute poses: better poses join tracks the first pass missed (the
#: 17 endoscopy frames with the mapper's model withheld: 0.222, 0.147, 0.143 deg median rotation
#: error after 1, 3, 5 times; 0.140 after 9).
REFINEMENTS = 3


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def similarity(shared, chain, triplet):
    """(s, Q, T) with X_chain = s Q X_triplet + T that maps the triplet's cameras ``shared`` (two
    or three views) onto the chain's: Q the chordal mean of their rotations' differences, s the
    ratio of their baselines' lengths (summed), T from their centres."""
    Q = _nearest_rotation(sum(chain[v][0].T @ triplet[v][0] for v in shared))
    pairs = [(a, b) for k, a in enumerate(shared) for b in shared[k + 1:]]
    s = sum(np.linalg.norm(chain[b][1] - chain[a][1]) for a, b in pairs) / sum(
        np.linalg.norm(triplet[b][1] - triplet[a][1]) for a, b in pairs)
    T = np.mean([chain[v][1] - s * Q @ triplet[v][1] for v in shared], axis=0)
    return s, Q, T


def chain_poses(estimates) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Image -> (cam_from_world R, centre) in the frame of the strongest triplet, from
    ``estimates`` (TripletEstimates, those with cameras): each next triplet (strongest first)
    sharing two images with the chain adds its third."""
    todo = sorted((t for t in estimates if t.cameras is not None), key=lambda t: -t.strength)
    if not todo:
        return {}
    first = todo.pop(0)
    poses = {v: (c.R, c.centre) for v, c in zip(first.views, first.cameras)}
    while True:
        nxt = next((t for t in todo if sum(v in poses for v in t.views) == 2), None)
        if nxt is None:
            return poses
        todo.remove(nxt)
        own = {v: (c.R, c.centre) for v, c in zip(nxt.views, nxt.cameras)}
        shared = [v for v in nxt.views if v in poses]
        s, Q, T = similarity(shared, poses, own)
        (new,) = (v for v in nxt.views if v not in poses)
        R, C = own[new]
        poses[new] = (R @ Q.T, s * Q @ C + T)


def _triangulated(model, database: Path, image_dir: Path, folder: Path):
    """The model's points triangulated anew from the database's matches at its poses (pycolmap's
    point triangulator, the poses held; ``MIN_TRI_ANGLE_DEG``, ``MAX_REPROJ_PX``)."""
    import pycolmap

    opts = pycolmap.IncrementalPipelineOptions()
    opts.triangulation.min_angle = MIN_TRI_ANGLE_DEG
    opts.mapper.filter_min_tri_angle = MIN_TRI_ANGLE_DEG
    opts.mapper.filter_max_reproj_error = MAX_REPROJ_PX
    folder.mkdir(parents=True, exist_ok=True)
    with pycolmap_log_level(2):
        return pycolmap.triangulate_points(model, str(database), str(image_dir), str(folder), clear_points=True, options=opts)


def _refined(model, database: Path, image_dir: Path, folder: Path, refine_cameras, threads: int, verbose: bool):
    """``REFINEMENTS`` times: the points triangulated anew, then bundle adjustment of every pose
    and point (and the focal lengths of ``refine_cameras``), the observations off by more than
    ``MAX_REPROJ_PX`` or under ``MIN_TRI_ANGLE_DEG`` dropped."""
    import pycolmap

    from .colmap import bundle_adjust

    for _ in range(REFINEMENTS):
        model = _triangulated(model, database, image_dir, folder)
        with pycolmap_log_level(1 if verbose else 2):
            bundle_adjust(model, refine_cameras, refine_principal_point=False, threads=threads)
        pycolmap.ObservationManager(model).filter_all_points3D(MAX_REPROJ_PX, MIN_TRI_ANGLE_DEG)
    return model


def _absolute_pose(model, db, image_id: int):
    """(pose or None, 2D-3D matches, inliers) of a database image on the model's points: its
    keypoints matched (the verified inliers) to a registered image's keypoint of a 3D point."""
    import pycolmap

    seen = {}
    for other in model.reg_image_ids():
        if not db.exists_two_view_geometry(image_id, other):
            continue
        points2D = model.image(other).points2D
        for k, j in np.asarray(db.read_two_view_geometry(image_id, other).inlier_matches).reshape(-1, 2):
            if k not in seen and points2D[j].has_point3D():
                seen[k] = points2D[j].point3D_id
    if len(seen) < MIN_POSE_INLIERS:
        return None, len(seen), 0
    keypoints = np.asarray(db.read_keypoints(image_id), np.float64)[:, :2]
    idx = np.array(sorted(seen))
    xyz = np.array([model.points3D[seen[k]].xyz for k in idx])
    camera = model.cameras[db.read_image(image_id).camera_id]
    fit = pycolmap.estimate_and_refine_absolute_pose(keypoints[idx], xyz, camera)
    if fit is None or fit["num_inliers"] < MIN_POSE_INLIERS:
        return None, len(seen), 0 if fit is None else int(fit["num_inliers"])
    return fit["cam_from_world"], len(seen), int(fit["num_inliers"])


def map_from_triplets(graph, triplets, database: Path, image_dir: Path, out: Path, ids, *, part=None, refine_cameras=(), lenses=None,
                      inlier_px: float = 1.0, executor=None, threads: int = 0, verbose: bool = True):
    """The model of the chained triplets (module doc) in ``out/0``, or None when fewer than
    three images could be chained. ``graph``: the mapping's view graph, ``triplets``: the run's
    (their views are initialised again with the focal lengths and principal points of their
    cameras in ``database``, held), ``ids``: image -> COLMAP id, ``part``: the images to
    register (a part of the view graph, ``sfm.parts``; None: all), ``refine_cameras``: the COLMAP
    cameras whose focal lengths bundle adjustment refines (the others are held); ``lenses`` and
    ``inlier_px`` as the run's triplets had them. Returns (model or None, image name -> why it
    is not registered, for the images the view graph connects)."""
    import pycolmap

    db = pycolmap.Database.open(str(database))
    try:
        cameras = {cam.camera_id: cam for cam in db.read_all_cameras()}
        images = [db.read_image(ids[v]) for v in range(graph.n_images)]
        focal = [cameras[im.camera_id].mean_focal_length() for im in images]
        pp = from_colmap_pixels([[cameras[im.camera_id].principal_point_x, cameras[im.camera_id].principal_point_y] for im in images])
        estimates = run_triplets(graph, [(t.views, t.strength) for t in triplets], pp, inlier_px=inlier_px, executor=executor,
                                 verbose=verbose, lenses=lenses, known_focal=focal)
        poses = chain_poses(estimates)
        failed = {v for t in estimates if t.cameras is None for v in t.views}
        connected = [v for v in (range(graph.n_images) if part is None else part) if graph.isolated_reason(v) is None]
        why = {images[v].name: "its triplets could not be initialised with its camera's focal length" if v in failed
               else "in no triplet that shares two images with the chain of triplets" for v in connected if v not in poses}
        if len(poses) < 3:
            return None, why
        model = pycolmap.Reconstruction()
        for cam in cameras.values():
            model.add_camera_with_trivial_rig(cam)

        def add(v, cam_from_world):
            keypoints = np.asarray(db.read_keypoints(ids[v]), np.float64)[:, :2]
            model.add_image_with_trivial_frame(pycolmap.Image(name=images[v].name, keypoints=keypoints, camera_id=images[v].camera_id,
                                                              image_id=ids[v]), cam_from_world)

        for v, (R, C) in poses.items():
            add(v, pycolmap.Rigid3d(pycolmap.Rotation3d(R), -R @ C))
        work = out.parent / (out.name + "-triangulation")
        model = _refined(model, database, image_dir, work, refine_cameras, threads, verbose)
        added = True
        while added:  # rounds of absolute poses on the points of the images registered so far
            added = False
            for v in connected:
                if ids[v] in model.images and model.image(ids[v]).has_pose:
                    continue
                pose, matched, inliers = _absolute_pose(model, db, ids[v])
                if pose is None:
                    why[images[v].name] = (f"absolute pose on the chain's points: {matched} 2D-3D matches, {inliers} inliers, "
                                           f"{MIN_POSE_INLIERS} needed")
                    continue
                add(v, pose)
                why.pop(images[v].name, None)
                added = True
            if added:
                model = _refined(model, database, image_dir, work, refine_cameras, threads, verbose)
    finally:
        db.close()
    shutil.rmtree(work, ignore_errors=True)
    shutil.rmtree(out, ignore_errors=True)
    (out / "0").mkdir(parents=True)
    model.write(str(out / "0"))
    return model, why
