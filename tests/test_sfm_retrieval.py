"""Pair selection for large photo sets: a vocabulary tree of the set's own descriptors finds the
overlapping pairs of a rendered courtyard walk (revisits included) without trying every pair,
and one bounded round of transitive pairs adds those with verified neighbours in common."""

from __future__ import annotations

from dataclasses import replace

import pytest

cv2 = pytest.importorskip("cv2")
pytest.importorskip("pycolmap")

from threeview.features import detect  # noqa: E402
from threeview.sfm.retrieval import EXHAUSTIVE_UP_TO, retrieval_pairs, transitive_pairs  # noqa: E402
from threeview.sfm.run import pair_selection  # noqa: E402
from threeview.sfm.synthetic import courtyard_walk, render_views, true_overlaps  # noqa: E402


def test_transitive_pairs_join_untried_images_with_verified_neighbours_in_common():
    # 0-1-2-3-4 verified in a chain, 0-2 tried and rejected; 5 alone.
    edges = {(0, 1): None, (1, 2): None, (2, 3): None, (3, 4): None}
    tried = {**edges, (0, 2): None}
    pairs = transitive_pairs(edges, tried, 6, per_image=1)
    assert pairs == [(1, 3), (2, 4)]
    assert transitive_pairs(edges, tried, 6, per_image=5) == [(1, 3), (2, 4)]
    # Image 2 has two candidates at one hop (0 is tried): with one per image each picks the nearest.
    fan = {(0, 9): None, (1, 9): None, (5, 9): None}
    assert transitive_pairs(fan, fan, 10, per_image=1) == [(0, 1), (1, 5)]


def test_auto_pairs_retrieve_only_for_a_photo_set_beyond_the_crossover():
    assert pair_selection("auto", EXHAUSTIVE_UP_TO, None) == "exhaustive"
    assert pair_selection("auto", EXHAUSTIVE_UP_TO + 1, None) == "retrieval"
    assert pair_selection("auto", 5000, 10) == "exhaustive"  # a sequence keeps its window
    assert pair_selection("retrieval", 10, None) == "retrieval"
    assert pair_selection("exhaustive", 5000, None) == "exhaustive"


def test_retrieval_finds_most_overlapping_pairs_of_a_walk_and_its_revisits(tmp_path):
    # The first 30 views of a 100-view walk and its last 15, which walk the start again.
    whole = courtyard_walk(100, image_size=(320, 240), seed=3)
    keep = [*range(30), *range(85, 100)]
    world = replace(whole, cameras=[whole.cameras[k] for k in keep], progress=whole.progress[keep])
    files = render_views(world, tmp_path / "views", seed=3)
    feats = [detect(cv2.imread(str(f)), n_features=1000) for f in files]
    neighbours = 16
    found = set(retrieval_pairs(feats, tmp_path, neighbours=neighbours, seed=0))
    # The pairs that share at least half their view: retrieval must not miss those (the
    # transitive round and the mapper find the weaker ones from them).
    truth = true_overlaps(world, min_share=0.5)
    n = len(files)
    assert len(found) <= n * neighbours < n * (n - 1) / 2
    revisits = {(i, j) for i, j in truth if i < 30 <= j}
    recall = len(found & truth) / len(truth)
    print(f"{len(truth)} strong pairs, recall {recall:.3f}, revisits found {len(found & revisits)} of {len(revisits)}; "
          f"recall of every overlap {len(found & true_overlaps(world)) / len(true_overlaps(world)):.3f}")
    # 16 of the 44 other images picked at random would find 36 % (measured: 85 %, revisits 87 %).
    assert recall >= 0.8, f"retrieval found {recall:.0%} of the {len(truth)} strongly overlapping pairs"
    assert revisits and len(found & revisits) >= 0.8 * len(revisits)
    assert not list(tmp_path.glob("vocabulary.bin")) and not list(tmp_path.glob("retrieval.db"))
