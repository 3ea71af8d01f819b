"""Which pairs of a large photo set to match: image retrieval instead of every pair.

COLMAP's vocabulary tree (pycolmap's ``VisualIndex``) is built from a sample of the set's own
SIFT descriptors, so no pre-trained tree has to be downloaded, and queried for each image's
``RETRIEVAL_NEIGHBOURS`` most similar images (``VocabTreePairGenerator``, COLMAP's
``vocab_tree_matcher``). After those pairs are verified, one round of transitive pairs (COLMAP's
``transitive_matcher``, bounded per image here) adds what retrieval missed between images with
verified neighbours in common. Both grow with the number of images, not its square.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from ..export import pycolmap_log_level, sift_uint8
from ..features import Features

#: Images retrieved per image. On the rendered courtyard walks (docs/scale.md) the pairs
#: matched (these, the transitive round's) covered 96 % of the truly overlapping pairs at 100
#: views (about 12 overlapping views each), 76 % at 200 and 70 % at 400 (about 21 each), every
#: view registered at each size: what retrieval misses, the overlaps found join anyway.
RETRIEVAL_NEIGHBOURS = 20
#: Transitive pairs tried per image, at most: those with the most verified neighbours in common.
TRANSITIVE_PER_IMAGE = 5
#: Visual words of the set's own vocabulary. On the courtyard walk 1024 words retrieved as well as
#: 2048 or 4096 (recall 0.93 / 0.92 / 0.87 at 20 neighbours) in a fifth of 4096's build time.
VISUAL_WORDS = 1024
#: Training descriptors per word: faiss's k-means asks for at least 39.
TRAINING_PER_WORD = 40
#: Up to this many images every pair is matched: on the courtyard walks retrieval took 81 s of
#: a run against every pair's 86 s at 50 views, 165 against 268 s at 100, the same
#: accuracy (docs/scale.md); below ~50 the vocabulary's build outweighs the pairs saved.
EXHAUSTIVE_UP_TO = 50


def retrieval_pairs(features: Sequence[Features], work_dir: Path, *, neighbours: int = RETRIEVAL_NEIGHBOURS,
                    seed: int = 0) -> list[tuple[int, int]]:
    """Pairs (i < j) of the images whose ``features`` are given, each image with its
    ``neighbours`` most similar ones by a vocabulary tree built from the images' own
    descriptors; the index and a database of the descriptors are written in ``work_dir``
    (which must exist) and removed afterwards."""
    import pycolmap

    n = len(features)
    if n < 2:
        return []
    work_dir = Path(work_dir)
    index_file, db_file = work_dir / "vocabulary.bin", work_dir / "retrieval.db"
    with pycolmap_log_level(2):
        write_vocabulary((f.descriptors for f in features), n, index_file, seed=seed)
        _write_descriptors(db_file, features)
        options = pycolmap.VocabTreePairingOptions()
        options.num_images = neighbours + 1  # the query image finds itself first
        options.vocab_tree_path = str(index_file)
        db = pycolmap.Database.open(str(db_file))
        try:
            found = pycolmap.VocabTreePairGenerator(options, db).all_pairs()
        finally:
            db.close()
    index_file.unlink(missing_ok=True)
    db_file.unlink(missing_ok=True)
    return sorted({(min(a, b) - 1, max(a, b) - 1) for a, b in found if a != b})


def write_vocabulary(descriptors: Iterable[np.ndarray], n_images: int, path: Path, *, seed: int = 0) -> None:
    """A vocabulary tree (pycolmap's ``VisualIndex``) of a sample of the SIFT ``descriptors``
    of ``n_images`` images (one (N, 128) array per image, OpenCV's or COLMAP's 0-255 scale,
    read one at a time: only the sample is kept), written to ``path``: ``VISUAL_WORDS`` words,
    fewer when the set is small (at least ``TRAINING_PER_WORD`` descriptors each)."""
    import pycolmap

    rng = np.random.default_rng(seed)
    per_image = max(1, -(-TRAINING_PER_WORD * VISUAL_WORDS // n_images))
    training = np.vstack([d[rng.choice(len(d), min(len(d), per_image), replace=False)] if len(d) else np.reshape(d, (0, 128))
                          for d in descriptors]).astype(np.float32)
    index = pycolmap.VisualIndex.create(128, 64)
    build = pycolmap.VisualIndex.BuildOptions()
    # One round of 10 k-means iterations retrieves as well as COLMAP's 3 x 100 here (docs/scale.md).
    build.num_visual_words = int(min(VISUAL_WORDS, max(16, len(training) // TRAINING_PER_WORD)))
    build.num_iterations, build.num_rounds = 10, 1
    index.build(build, pycolmap.FeatureDescriptorsFloat(pycolmap.FeatureExtractorType.SIFT, training))
    index.write(str(path))


def _write_descriptors(path: Path, features: Sequence[Features]) -> None:
    """A COLMAP database holding only what retrieval reads: images (one camera) and their
    keypoints and descriptors; image ``v`` has id ``v + 1``."""
    import pycolmap


    path.unlink(missing_ok=True)
    rec = pycolmap.Reconstruction()
    camera = pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.SIMPLE_PINHOLE, 1.0, 1, 1)
    rec.add_camera_with_trivial_rig(camera)
    for v in range(len(features)):
        rec.add_image_with_trivial_frame(pycolmap.Image(name=f"{v}", camera_id=1, image_id=v + 1))
    db = pycolmap.Database.open(str(path))
    try:
        db.write_camera(camera, use_camera_id=True)
        for rig in rec.rigs.values():
            db.write_rig(rig, use_rig_id=True)
        for frame in rec.frames.values():
            db.write_frame(frame, use_frame_id=True)
        for v, feats in enumerate(features):
            db.write_image(rec.images[v + 1], use_image_id=True)
            db.write_keypoints(v + 1, np.asarray(feats.keypoints, np.float32))
            db.write_descriptors(v + 1, pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, sift_uint8(feats.descriptors)))
    finally:
        db.close()


def transitive_pairs(edges, tried, n_images: int, per_image: int = TRANSITIVE_PER_IMAGE) -> list[tuple[int, int]]:
    """Pairs (i < j) not yet ``tried`` whose images share verified neighbours (``edges``: pairs
    with a verified F), for each image those ``per_image`` with the most neighbours in common
    (ties: the nearer index); one round of COLMAP's transitive matching, bounded."""
    adjacent: list[set[int]] = [set() for _ in range(n_images)]
    for i, j in edges:
        adjacent[i].add(j)
        adjacent[j].add(i)
    chosen = set()
    for i in range(n_images):
        common = Counter(k for j in adjacent[i] for k in adjacent[j] if k != i and k not in adjacent[i])
        ranked = sorted((k for k in common if (min(i, k), max(i, k)) not in tried), key=lambda k: (-common[k], abs(k - i), k))
        chosen.update((min(i, k), max(i, k)) for k in ranked[:per_image])
    return sorted(chosen)
