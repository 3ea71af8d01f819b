"""The per-image, per-frame, per-model and zoom parts of ``sfm``'s report: where each image
went (its model, its mapped camera) or why it is in none."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..export import from_colmap_pixels
from .inputs import ImageSet, frame_name
from .parts import MappedPart, small_part_reason
from .viewgraph import ViewGraph
from .zoom import ZoomFit


def model_folder(k: int) -> str:
    """Where model ``k`` (largest first) and its outputs go in OUT: the largest at the top, as a
    run of one model writes it; each other in ``models/k/``."""
    return "." if k == 0 else f"models/{k}"


def registered_in(mapped: list[MappedPart]) -> dict:
    """Image name -> (index of its model, the model, its pycolmap.Image) over the mapped parts
    that have a model (``mapped`` largest first, as their models are numbered)."""
    models = [m.model for m in mapped if m.model is not None]
    return {im.name: (k, model, im) for k, model in enumerate(models) for im in model.images.values() if im.has_pose}


def not_registered_reason(v: int, graph: ViewGraph, names, mapped: list[MappedPart], overlapping: str) -> str:
    """Why image ``v`` of ``graph`` is in no model: it overlaps no image, its part of the graph
    is too small for a model, or the mapping of its part found no model or left it out
    (``overlapping``: what it overlaps, in words)."""
    why = graph.isolated_reason(v) or small_part_reason(graph, v, names)
    if why is not None:
        return why
    own = next((m for m in mapped if v in m.part.images), None)
    if own is None or own.model is None:
        return "the mapper found no model" + (" of its part of the view graph" if len(mapped) > 1 else "")
    return f"the mapper did not register it ({overlapping})"


def image_reports(names, graph, triplets, calibrations, camera_of, mapped, sizes):
    reg = registered_in(mapped)
    out = []
    for v, name in enumerate(names):
        cal = calibrations[camera_of[v]]
        in_triplets = [t for t in triplets if v in t.views]
        entry = {"name": name, "image_size": list(sizes[v]), "registered": name in reg,
                 "view_graph_neighbours": [names[n] for n in graph.neighbours(v)],
                 "triplets": len(in_triplets), "reliable_triplets": sum(t.reliable for t in in_triplets),
                 "self_calibration": {"focal_length": cal.focal_length, "rel_std": cal.rel_std, "determined": cal.determined,
                                      "statement": cal.statement, "prior_for_mapping": cal.prior, "prior_source": cal.prior_statement,
                                      "image_prior": cal.image_prior, "image_prior_source": cal.image_prior_source or None}}
        if name in reg:
            k, model, im = reg[name]
            pose = im.cam_from_world()
            cam = model.cameras[im.camera_id]
            entry["model"] = k
            entry["mapped"] = {"focal_length": float(cam.mean_focal_length()), "focal_length_source": cal.mapped_focal_source,
                               "camera_model": cam.model.name, "params": [float(v) for v in cam.params],
                               "principal_point": from_colmap_pixels([cam.principal_point_x, cam.principal_point_y]).tolist(),
                               "cam_from_world_R": pose.rotation.matrix().tolist(), "cam_from_world_t": np.asarray(pose.translation).tolist()}
        else:
            entry["not_registered_because"] = not_registered_reason(
                v, graph, names, mapped, f"{len(graph.neighbours(v))} overlapping images, {len(in_triplets)} triplets")
        out.append(entry)
    return out


def frame_reports(images: ImageSet, names, mapped: list[MappedPart], mapping: ViewGraph):
    """Per frame of a video (after the frame step), in frame order: keyframe or not,
    registered (in which model) or why not (``mapping``: the view graph the mapper had, keyframes first)."""
    reg = registered_in(mapped)
    frames = [*zip(images.frame_indices, names), *((f, frame_name(f)) for f in images.between)]  # mapping's order
    mapping_names = [name for _, name in frames]
    out = []
    for v, (f, name) in enumerate(frames):
        entry = {"frame": f, "name": name, "keyframe": v < len(names), "registered": name in reg}
        if name in reg:
            entry["model"] = reg[name][0]
        elif v >= mapping.n_images:
            entry["not_registered_because"] = "not matched: the keyframes have no view graph"
        else:
            entry["not_registered_because"] = not_registered_reason(
                v, mapping, mapping_names, mapped, "overlaps " + ", ".join(frames[u][1] for u in mapping.neighbours(v)))
        out.append(entry)
    return sorted(out, key=lambda e: e["frame"])


def zoom_report(zoom: ZoomFit, images: ImageSet, calibrations, mapped: list[MappedPart], camera_names) -> dict:
    """The zoom fit (``ZoomFit.report``) over every frame, how the video was mapped, and per
    frame its mapped focal length (None where not registered)."""
    frames = sorted([*images.frame_indices, *images.between])
    out = zoom.report(frames) | {"mapped_as": "zoom: one camera per frame" if zoom.zooms else "single: one camera"}
    reg = registered_in(mapped)
    name_of = {f: frame_name(f) for f in images.between} | dict(zip(images.frame_indices, images.names))
    for entry in out["frames"]:
        hit = reg.get(name_of[entry["frame"]])
        entry["mapped_focal_length"] = None if hit is None else float(hit[1].cameras[hit[2].camera_id].mean_focal_length())
    out["frames_determined"] = sum(e["determined"] for e in out["frames"]) if zoom.zooms else None
    return out


def models_report(mapped: list[MappedPart], names) -> list[dict]:
    """Per model, largest first: where it is, its images, its seed pair and chain."""
    out = []
    for k, m in enumerate(m for m in mapped if m.model is not None):
        registered = {im.name for im in m.model.images.values() if im.has_pose}
        out.append({"model": k, "sparse": f"sparse/{k}", "colmap": str(Path(model_folder(k)) / "colmap"),
                    "registered": len(registered), "points": int(m.model.num_points3D()),
                    "images": [n for n in names if n in registered], "seed_pair": m.seed_report, "chain": m.chain_report})
    return out
