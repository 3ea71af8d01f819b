"""The frames of a video between its keyframes, registered into the keyframes' model with
COLMAP's engine: each frame's SIFT features matched with its nearest registered keyframes,
whose observed 3D points give 2D-3D correspondences, and ``pycolmap.estimate_and_refine_absolute_pose``
(LO-RANSAC P3P, then a non-linear refinement) with the keyframes' camera held. The frame is
added to the model with its inlier observations; the keyframes' poses and points are left as
the mapper made them."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..export import to_colmap_pixels
from ..pipeline import detect, match
from .inputs import frame_name
from .progress import progress
from .viewgraph import FeatureSettings

#: Registered keyframes on each side of a frame (by frame index) whose points it is matched to.
NEIGHBOUR_KEYFRAMES = 2
#: COLMAP's own acceptance of an image registration (IncrementalMapperOptions:
#: abs_pose_min_num_inliers, abs_pose_min_inlier_ratio, abs_pose_max_error).
MIN_INLIERS = 30
MIN_INLIER_RATIO = 0.25
MAX_ERROR_PX = 12.0


def _correspondences(feats, matches, keyframe_images):
    """Unique 2D-3D correspondences of a frame's features through its matches with keyframes
    (pycolmap images, nearest first): (frame keypoint indices, 3D point ids)."""
    chosen: dict[int, int] = {}  # 3D point id -> frame keypoint
    used: set[int] = set()
    for m, image in zip(matches, keyframe_images):
        for a, b in m:
            p2 = image.points2D[int(b)]
            if p2.has_point3D() and p2.point3D_id not in chosen and int(a) not in used:
                chosen[p2.point3D_id] = int(a)
                used.add(int(a))
    ids = np.array(list(chosen), np.int64)
    return np.array([chosen[i] for i in ids], np.int64), ids


def register_between(model, images, names, graph, settings: FeatureSettings, *, mask=None, seed: int = 0,
                     verbose: bool = True) -> list[dict]:
    """Register ``images.between`` (frames that are not keyframes) into ``model`` in place,
    each with the camera of its nearest registered keyframe (a video's frames share one).
    Returns one report entry per frame of ``images.between``: its frame index and name,
    whether it is registered, and how or why not."""
    import pycolmap

    reg_names = {im.name for im in model.images.values() if im.has_pose}
    keyframe_at = {f: v for v, f in enumerate(images.frame_indices)}
    registered_keys = sorted(f for f, v in keyframe_at.items() if names[v] in reg_names)
    entries = {}
    by_name = {im.name: im for im in model.images.values()}
    next_id = max(model.images) + 1
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = MAX_ERROR_PX
    est.ransac.min_inlier_ratio = MIN_INLIER_RATIO
    est.ransac.random_seed = seed
    refine = pycolmap.AbsolutePoseRefinementOptions()
    refine.refine_focal_length = False
    refine.refine_extra_params = False

    def near(f):
        before = [k for k in registered_keys if k < f][-NEIGHBOUR_KEYFRAMES:]
        after = [k for k in registered_keys if k > f][:NEIGHBOUR_KEYFRAMES]
        return sorted(before + after, key=lambda k: abs(k - f))

    def matched(item):
        """(features, matches with each near keyframe) of one frame: OpenCV and the matcher
        release the GIL, so threads."""
        f, img = item
        feats = detect(img, n_features=settings.n_features, max_size=settings.max_size, mask=mask, clahe=settings.clahe,
                       contrast_threshold=settings.contrast_threshold)
        return feats, [match(feats, graph.features[keyframe_at[k]]) for k in near(f)]

    todo = [(f, img) for f, img in images.between if near(f)]
    for f, _ in images.between:
        entries[f] = {"frame": f, "name": frame_name(f), "keyframe": False, "registered": False,
                      "not_registered_because": "no registered keyframe to register it against"}
    threads = os.cpu_count() or 1

    def batches(pool):
        # A few frames at a time: a long video's features would not all fit in memory.
        for start in range(0, len(todo), 2 * threads):
            chunk = todo[start:start + 2 * threads]
            yield from zip(chunk, pool.map(matched, chunk))

    with ThreadPoolExecutor(max_workers=threads) as pool:
        for (f, _), (feats, matches) in progress(batches(pool), total=len(todo), desc="frames between keyframes", verbose=verbose):
            entry = entries[f]
            keys = near(f)
            via = ", ".join(names[keyframe_at[k]] for k in keys)
            kp, point_ids = _correspondences(feats, matches, [by_name[names[keyframe_at[k]]] for k in keys])
            if len(kp) < MIN_INLIERS:
                entry["not_registered_because"] = f"{len(kp)} 2D-3D correspondences through the keyframes {via}, {MIN_INLIERS} needed"
                continue
            # The nearest keyframe's camera (a video's frames share one), held as the mapper held or refined it.
            camera = model.cameras[by_name[names[keyframe_at[keys[0]]]].camera_id]
            points3D = np.array([model.points3D[int(i)].xyz for i in point_ids])
            pose = pycolmap.estimate_and_refine_absolute_pose(to_colmap_pixels(feats.keypoints[kp]), points3D, camera, est, refine)
            inliers = 0 if pose is None else int(pose["num_inliers"])
            if inliers < max(MIN_INLIERS, MIN_INLIER_RATIO * len(kp)):
                entry["not_registered_because"] = (f"absolute pose: {inliers} inliers of {len(kp)} 2D-3D correspondences through "
                                                   f"the keyframes {via}; {MIN_INLIERS} and {MIN_INLIER_RATIO:.0%} needed")
                continue
            model.add_image_with_trivial_frame(pycolmap.Image(name=entry["name"], keypoints=to_colmap_pixels(feats.keypoints),
                                                              camera_id=camera.camera_id, image_id=next_id), pose["cam_from_world"])
            inlier = np.asarray(pose["inlier_mask"], bool)
            for a, pid in zip(kp[inlier], point_ids[inlier]):
                model.add_observation(int(pid), pycolmap.TrackElement(next_id, int(a)))
            next_id += 1
            entry.pop("not_registered_because")
            entry["registered"] = True
            entry["registration"] = (f"absolute pose (pycolmap, camera held): {inliers} inliers of {len(kp)} 2D-3D "
                                     f"correspondences through the keyframes {via}")
    return [entries[f] for f, _ in images.between]
