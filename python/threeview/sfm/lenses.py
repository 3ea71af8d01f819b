"""Each lens's radial distortion self-calibrated from the view graph before the triplets
(``threeview.lens``), and what it means for the focal lengths decomposed after it.

A lens is the images of one size and, where their EXIF gives one, one focal length (a zoom
setting); its division model is estimated from the matches of its strongest pairs. With a
camera model that has a radial term, a visible distortion is removed from the keypoints the
triplets see and handed to the mapper as its start; with a pinhole model it is not, and the
focal lengths decomposed from distorted pixels are flagged as biased, never as determined."""

from __future__ import annotations

from ..errors import ThreeViewError
from ..lens import LensCalibration, estimate_lens, judge_lens
from .viewgraph import ViewGraph

#: The strongest pairs (by F inliers) of a lens whose matches estimate its distortion: the
#: profile costs a RANSAC and an F fit per pair and evaluation, and 30 pairs of 600 matches
#: determine one parameter far beyond the noise (docs/lens.md).
LENS_PAIRS = 30


def lens_groups(image_sizes, exif_focal=None, camera_models=None) -> list[list[int]]:
    """Images of one size and one EXIF focal length (images without one: one lens per size), and
    of one camera model where ``camera_models`` gives each image's (a COLMAP database's cameras)."""
    exif_focal = [None] * len(image_sizes) if exif_focal is None else exif_focal
    camera_models = [None] * len(image_sizes) if camera_models is None else camera_models
    groups: dict = {}
    for v, (size, f, model) in enumerate(zip(image_sizes, exif_focal, camera_models)):
        groups.setdefault((tuple(size), None if f is None else round(float(f), 1), model), []).append(v)
    return list(groups.values())


def calibrate_lenses(graph: ViewGraph, groups, principal_points, camera_models) -> list[LensCalibration]:
    """One ``LensCalibration`` per group of ``lens_groups`` from the view graph's edges inside it,
    judged for its camera model (``camera_models``: one per group)."""
    out = []
    for images, camera_model in zip(groups, camera_models):
        members = set(images)
        edges = sorted((e for (i, j), e in graph.edges.items() if i in members and j in members), key=lambda e: -e.num_inliers)
        pairs = [(graph.features[e.i].keypoints[e.matches[:, 0]], graph.features[e.j].keypoints[e.matches[:, 1]])
                 for e in edges[:LENS_PAIRS]]
        size, pp = graph.image_sizes[images[0]], principal_points[images[0]]
        try:
            est = estimate_lens(pairs, size, pp) if pairs else None
            error = None if pairs else "no pair of its images overlaps"
        except ThreeViewError as exc:
            est, error = None, str(exc)
        out.append(judge_lens(images, est, error, camera_model))
    return out


def lens_of_images(lenses: list[LensCalibration], n_images: int) -> list[LensCalibration | None]:
    out: list[LensCalibration | None] = [None] * n_images
    for lens in lenses:
        for v in lens.images:
            out[v] = lens
    return out

