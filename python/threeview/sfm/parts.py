"""The view graph's connected parts, each mapped into a model of its own.

The mapper registers an image only through its matches with images already registered, so
images that no chain of edges (verified pairs) joins can never be in one model: a folder of
several unrelated scenes has one part per scene. Mapped together, one incremental mapping
stalls at the end of its part and COLMAP's fallbacks keep only the largest model. Each part of
at least ``MIN_MODEL_IMAGES`` images is therefore mapped on its own (the mapper restricted to
its images), and the models are numbered by size as COLMAP numbers its several models:
``sparse/0``, ``sparse/1``, ... A run whose graph has one such part maps as it always did,
every image of the database in one mapping."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .viewgraph import ViewGraph

#: Fewest images of a part that is mapped: COLMAP keeps no model of fewer (``min_model_size``,
#: as ``colmap.map_incremental`` sets it), and a triplet, the self-calibration's unit, needs three.
MIN_MODEL_IMAGES = 3


@dataclass(frozen=True)
class Part:
    """Images mapped together: indices into the mapping's view graph, the COLMAP ids of their
    cameras, and the image names the mapper is restricted to (None: every image of the
    database, the run of a graph of one part)."""

    images: tuple[int, ...]
    cameras: frozenset[int]
    image_names: tuple[str, ...] | None


@dataclass
class MappedPart:
    """A part's mapping: its model (a ``pycolmap.Reconstruction``, None when the mapper found
    none), the COLMAP ids of the cameras the mapper held, the seed pair's report, the chain's
    report (``run.map_images``) and the folder the mapper wrote it into."""

    part: Part
    model: object | None
    held: set[int]
    seed_report: dict | None
    chain_report: dict | None
    sparse: Path

    @property
    def registered(self) -> int:
        return 0 if self.model is None else self.model.num_reg_images()


def connected_parts(graph: ViewGraph) -> list[list[int]]:
    """The connected components of the graph's edges, largest first (then by their first
    image), each in image order; an image without edges is a part of its own."""
    parent = list(range(graph.n_images))

    def root(v: int) -> int:
        while parent[v] != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    for i, j in graph.edges:
        parent[root(i)] = root(j)
    parts: dict[int, list[int]] = {}
    for v in range(graph.n_images):
        parts.setdefault(root(v), []).append(v)
    return sorted(parts.values(), key=lambda p: (-len(p), p[0]))


def mapping_parts(graph: ViewGraph, names, camera_groups) -> list[Part]:
    """The parts to map: each connected part of at least ``MIN_MODEL_IMAGES`` images, or, when
    there is at most one, a single part of every image (the mapper unrestricted, as before
    parts existed). ``camera_groups``: per camera (COLMAP id - 1) its images."""
    camera_of = {v: g + 1 for g, images in enumerate(camera_groups) for v in images}
    big = [p for p in connected_parts(graph) if len(p) >= MIN_MODEL_IMAGES]
    if len(big) <= 1:
        return [Part(tuple(range(graph.n_images)), frozenset(camera_of.values()), None)]
    return [Part(tuple(p), frozenset(camera_of[v] for v in p), tuple(names[v] for v in p)) for p in big]


def small_part_reason(graph: ViewGraph, v: int, names) -> str | None:
    """Why image ``v``, which has edges, is in no mapped part: its connected part has fewer
    than ``MIN_MODEL_IMAGES`` images; None when it is large enough."""
    part = next(p for p in connected_parts(graph) if v in p)
    if len(part) >= MIN_MODEL_IMAGES or len(part) == 1:
        return None
    others = ", ".join(names[u] for u in part if u != v)
    return (f"overlaps only {others}, which no other image overlaps: a part of the view graph of {len(part)} images, "
            f"{MIN_MODEL_IMAGES} needed for a model")
