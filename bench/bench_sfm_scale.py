"""How threeview sfm's cost grows with the photo set: rendered courtyard walks of N views
(``threeview.sfm.synthetic.courtyard_walk``: 640 x 480, a focal length per view in 0.7-1.4 x the
width, the last 15 % of the views revisiting the start), ``threeview sfm`` with its defaults
(pairs by retrieval beyond ``EXHAUSTIVE_UP_TO`` images) beside pycolmap in the same run (one
SIMPLE_RADIAL camera per image as its default; exhaustive matching up to ``EXHAUSTIVE_UP_TO``
images, beyond that its vocabulary-tree matcher with a tree built from the set's own descriptors
as threeview builds its own, since no pre-trained tree can be downloaded here; incremental
mapping). Each run is a process of its own, so that its peak memory (ru_maxrss) is its own. At
the crossover sizes threeview runs with every pair matched and with retrieval; at the
``--global`` sizes also with pycolmap's global mapper (GLOMAP) instead of the incremental one.
Writes docs/scale.md.

Errors against the true cameras: registered views; focal error |f - f_true| / f_true per
registered view (median, largest, share within 1 %); rotation error over every pair of registered
views (median of the angle of R_j R_i^T against the truth); trajectory error, the RMS of the
camera centres after the best similarity onto the truth, in % of the true path's length; and
for threeview the recall of the pairs it matched among the truly overlapping pairs
(``true_overlaps``).

Run: nice -n 10 .venv/bin/python bench/bench_sfm_scale.py [--sizes 100,200] [--crossover 50,100] [--global 200]
(the rendered walks are cached under CACHE).
"""

from __future__ import annotations

import datetime
import resource
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from itertools import combinations
from multiprocessing import get_context
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_sfm_endoscopy import umeyama_rms  # noqa: E402
from record import commit, machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "scale.md"
CACHE = Path("/tmp/threeview-eval-cache/courtyard")
SIZE = (640, 480)


def walk(n: int):
    """The courtyard walk of ``n`` views (seed ``n``) and its rendered folder, rendered once."""
    from threeview.sfm.synthetic import courtyard_walk, render_views

    world = courtyard_walk(n, SIZE, seed=n)
    folder = CACHE / f"{n}"
    done = folder / "complete"
    if not done.exists():
        t0 = time.perf_counter()
        render_views(world, folder, seed=n)
        done.write_text(f"{time.perf_counter() - t0:.1f} s\n")
    return world, folder


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _poses(model) -> dict:
    """name -> (focal, cam_from_world R, centre) of the registered images of a model."""
    out = {}
    for im in model.images.values():
        if im.has_pose:
            p = im.cam_from_world()
            R = p.rotation.matrix()
            out[im.name] = (float(model.cameras[im.camera_id].params[0]), R, -R.T @ np.asarray(p.translation))
    return out


def threeview_job(folder: str, out: str, pairs: str, mapper: str) -> dict:
    from threeview.sfm import SfmOptions, sfm

    t0 = time.perf_counter()
    res = sfm(Path(folder), Path(out), SfmOptions(pairs=pairs, mapper=mapper, verbose=False), overwrite=True)
    seconds = time.perf_counter() - t0
    poses = _poses(res.models[0]) if res.models else {}  # the largest model: the others are pieces
    tried = [tuple(p["pair"]) for p in res.report["view_graph"]["pairs"]]
    return {"seconds": seconds, "peak_mib": _peak_mib(), "poses": poses, "stages": res.stage_seconds, "tried": tried,
            "models": len(res.models)}


def pycolmap_job(folder: str, work: str, exhaustive: bool, mapper: str) -> dict:
    import pycolmap

    from threeview.export import pycolmap_log_level

    work = Path(work)
    db = work / "database.db"
    stages = {}
    t0 = time.perf_counter()
    with pycolmap_log_level(2):
        pycolmap.extract_features(db, folder, camera_mode=pycolmap.CameraMode.PER_IMAGE, device=pycolmap.Device.cpu)
        stages["features"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        if exhaustive:
            pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
        else:
            tree = work / "vocabulary.bin"
            _build_tree(db, tree)
            pairing = pycolmap.VocabTreePairingOptions()
            pairing.vocab_tree_path = str(tree)
            pairing.num_images = 21  # its 20 nearest and itself, as threeview retrieves
            pycolmap.match_vocabtree(db, pairing_options=pairing, device=pycolmap.Device.cpu)
        stages["matching"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        (work / "sparse").mkdir()
        if mapper == "global":
            models = pycolmap.global_mapping(db, folder, work / "sparse", pycolmap.GlobalPipelineOptions())
        else:
            models = pycolmap.incremental_mapping(db, folder, work / "sparse")
        stages["mapping"] = time.perf_counter() - t1
    seconds = time.perf_counter() - t0
    best = max(models.values(), key=lambda m: m.num_reg_images()) if models else None
    return {"seconds": seconds, "peak_mib": _peak_mib(), "poses": _poses(best) if best is not None else {}, "stages": stages,
            "models": len(models)}


def _build_tree(db_path: Path, tree: Path) -> None:
    """A vocabulary tree of the database's descriptors, as threeview builds its own."""
    import pycolmap

    from threeview.sfm.retrieval import write_vocabulary

    db = pycolmap.Database.open(str(db_path))
    try:
        ids = [im.image_id for im in db.read_all_images()]
        write_vocabulary((np.asarray(db.read_descriptors(i).data) for i in ids), len(ids), tree)
    finally:
        db.close()


def score(run: dict, world, names: list[str]) -> dict:
    poses = run["poses"]
    reg = [k for k, n in enumerate(names) if n in poses]
    cams = world.cameras
    out = {"registered": len(reg)}
    if len(reg) < 3:
        return out | {"focal_median": np.nan, "focal_max": np.nan, "within_1": 0.0, "rotation": np.nan, "trajectory": np.nan}
    from threeview.synthetic import rotation_angle_deg

    ferr = np.array([abs(poses[names[k]][0] / cams[k].K[0, 0] - 1) * 100 for k in reg])
    rot = [rotation_angle_deg(poses[names[b]][1] @ poses[names[a]][1].T, cams[b].R @ cams[a].R.T) for a, b in combinations(reg, 2)]
    true_centres = np.array([-cams[k].R.T @ cams[k].t for k in range(len(cams))])
    path = float(np.linalg.norm(np.diff(true_centres, axis=0), axis=1).sum())
    rms = umeyama_rms(np.array([poses[names[k]][2] for k in reg]), true_centres[reg])
    return out | {"focal_median": float(np.median(ferr)), "focal_max": float(ferr.max()), "within_1": float(np.mean(ferr <= 1)),
                  "rotation": float(np.median(rot)), "trajectory": 100 * rms / path}


def recall(run: dict, world, names: list[str]) -> tuple[float, int]:
    from threeview.sfm.synthetic import true_overlaps

    index = {n: k for k, n in enumerate(names)}
    tried = {tuple(sorted((index[a], index[b]))) for a, b in run["tried"]}
    truth = true_overlaps(world)
    return len(tried & truth) / len(truth), len(tried)


def in_process(fn, *args) -> dict:
    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()


def main():
    from threeview.sfm.retrieval import EXHAUSTIVE_UP_TO
    from threeview.sfm.run import pair_selection

    args = sys.argv[1:]
    sizes = [int(v) for v in args[args.index("--sizes") + 1].split(",")] if "--sizes" in args else [100, 200, 400]
    crossover = [int(v) for v in args[args.index("--crossover") + 1].split(",")] if "--crossover" in args else [50, 100]
    global_at = [int(v) for v in args[args.index("--global") + 1].split(",")] if "--global" in args else []
    provenance = f"run at commit {commit()}, {machine()} at the start"
    rows, timing = [], {}
    for n in sorted(set(sizes) | set(crossover) | set(global_at)):
        world, folder = walk(n)
        names = sorted(p.name for p in folder.glob("*.jpg"))
        # The defaults at each size; at a crossover size both pair selections.
        runs = [("threeview sfm", "auto", "incremental")] if n in sizes else []
        if n in crossover:
            runs += [(f"threeview sfm, {label}", pairs, "incremental") for label, pairs in (("every pair", "exhaustive"), ("retrieval", "retrieval"))
                     if n not in sizes or pair_selection("auto", n, None) != pairs]
        if n in global_at:
            runs.append(("threeview sfm, global mapper", "auto", "global"))
        for label, pairs, mapper in runs:
            with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
                run = in_process(threeview_job, str(folder), str(Path(tmp) / "out"), pairs, mapper)
            s = score(run, world, names)
            r, tried = recall(run, world, names)
            row = (n, label, s, run, f"{tried} ({100 * r:.0f} % of the true pairs)")
            print(row[:3], {k: round(v, 1) for k, v in run["stages"].items()}, run["seconds"], run["peak_mib"], row[4], flush=True)
            rows.append(row)
            timing[(label, n)] = run["seconds"]
        peers = (["incremental"] if n in sizes else []) + (["global"] if n in global_at else [])
        for mapper in peers:
            with tempfile.TemporaryDirectory(prefix="bench-scale-pycolmap-") as tmp:
                run = in_process(pycolmap_job, str(folder), tmp, n <= EXHAUSTIVE_UP_TO, mapper)
            s = score(run, world, names)
            label = "pycolmap, " + ("every pair" if n <= EXHAUSTIVE_UP_TO else "vocabulary tree") + (", global mapper" if mapper == "global" else "")
            print((n, label, s), {k: round(v, 1) for k, v in run["stages"].items()}, run["seconds"], run["peak_mib"], flush=True)
            rows.append((n, label, s, run, ""))
            timing[("pycolmap" if mapper == "incremental" else label, n)] = run["seconds"]
    write_doc(rows, timing, sizes, provenance)


def write_doc(rows, timing, sizes, provenance):
    from threeview.sfm.retrieval import EXHAUSTIVE_UP_TO, RETRIEVAL_NEIGHBOURS

    header = ("| views | method | registered | focal error median / largest | within 1 % | rotation error (pairs, median) | "
              "trajectory error | pairs matched | wall time | peak memory | stages |")
    lines = ["# Large photo sets: how the cost grows", "",
             f"Written by `bench/bench_sfm_scale.py` on {datetime.date.today().isoformat()}, {provenance}.", "",
             "Rendered courtyard walks (`threeview.sfm.synthetic.courtyard_walk`: 640 x 480 JPEGs, each view its own focal "
             "length in 0.7-1.4 x the width, the last 15 % of the views revisiting the start from nearer the centre), "
             f"`threeview sfm` with its defaults (every pair up to {EXHAUSTIVE_UP_TO} images, beyond that each image's "
             f"{RETRIEVAL_NEIGHBOURS} nearest by a vocabulary tree of the set's own descriptors and a round of transitive "
             "pairs) beside pycolmap with its defaults (a SIMPLE_RADIAL camera per image, incremental mapping; its "
             "vocabulary-tree matcher beyond that size, with a tree built as threeview builds its own), in the same run, each "
             "in a process of its own (peak memory: its ru_maxrss). How each error is measured: the script's docstring.", "",
             header, "|" + "---|" * (header.count("|") - 1)]
    for n, label, s, run, pairs in rows:
        stages = ", ".join(f"{k} {v:.0f} s" for k, v in run["stages"].items() if v >= 1)
        lines.append(f"| {n} | {label} | {s['registered']}/{n} | {s['focal_median']:.2f} / {s['focal_max']:.2f} % | "
                     f"{100 * s['within_1']:.1f} % | {s['rotation']:.3f} deg | {s['trajectory']:.2f} % | {pairs} | "
                     f"{run['seconds']:.0f} s | {run['peak_mib']:.0f} MiB | {stages} |")
    lines.append("")
    ordered = sorted(sizes)
    if len(ordered) >= 2:
        lo, hi = ordered[0], ordered[-1]
        for method in ("threeview sfm", "pycolmap"):
            if (method, lo) in timing and (method, hi) in timing:
                exponent = np.log(timing[(method, hi)] / timing[(method, lo)]) / np.log(hi / lo)
                lines.append(f"- {method}: wall time grows as N^{exponent:.2f} from {lo} to {hi} views "
                             f"({timing[(method, lo)]:.0f} -> {timing[(method, hi)]:.0f} s); "
                             f"{timing[(method, hi)] / hi:.2f} s per view at {hi}.")
        for n in ordered:
            if ("threeview sfm", n) in timing and ("pycolmap", n) in timing:
                lines.append(f"- {n} views: threeview / pycolmap wall time {timing[('threeview sfm', n)] / timing[('pycolmap', n)]:.2f}x.")
    DOC.write_text("\n".join(lines) + "\n")
    print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
