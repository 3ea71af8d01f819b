"""The three Strecha scenes in one folder (fountain-P11, Herz-Jesus-P8, castle-P19: 38 images,
names prefixed by their scene), ``threeview sfm`` with its defaults (one camera per image, no
prior, features at 1536 px), beside pycolmap with its defaults on the same folder in the same
run (``extract_features``, ``match_exhaustive``, ``incremental_mapping``); writes
docs/multiscene.md (date, commit, machine).

Per model and per scene with at least two images in it (fountain-P11 and castle-P19 share a
courtyard, so a model may rightly hold both), against that scene's ground-truth cameras: the
focal errors |f - f_true| / f_true (median and largest), the rotation errors (median over every pair of its images of the
angle of R_j R_i^T against the truth, as bench_sfm_strecha measures, and median and largest of
each image's after the scene's rotations are aligned to the truth's by their chordal mean);
and per scene which models hold its images.

Run: nice -n 10 .venv/bin/python bench/bench_sfm_multiscene.py [--keep DIR] [DATA_DIR]
(--keep: threeview's and pycolmap's outputs are kept in DIR.)
"""

from __future__ import annotations

import datetime
import sys
import tempfile
import time
from collections import Counter
from itertools import combinations
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import commit, machine  # noqa: E402

from threeview.datasets import read_strecha_camera  # noqa: E402
from threeview.sfm import SfmOptions, sfm  # noqa: E402
from threeview.synthetic import rotation_angle_deg  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "multiscene.md"
SCENES = ("fountain-P11", "Herz-Jesus-P8", "castle-P19")
SEP = "__"  # scene + SEP + image name: the scene of an image is in its name


def gather(data: Path, folder: Path):
    """Symlinks to every scene's images in ``folder``; (names, name -> true camera)."""
    truth = {}
    for scene in SCENES:
        for image in sorted((data / "strecha" / scene / "images").glob("*.jpg")):
            name = f"{scene}{SEP}{image.name}"
            (folder / name).symlink_to(image)
            truth[name] = read_strecha_camera(data / "strecha" / scene / "cameras" / f"{image.name}.camera")
    return sorted(truth), truth


def scene_of(name: str) -> str:
    return name.split(SEP)[0]


def _nearest_rotation(M):
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def score(model, truth) -> dict:
    """One model's images, its scene (the one most of its images are of), purity, and per scene
    with at least two images in it the errors against ``truth`` (module doc): each scene's ground
    truth has its own frame, so they are aligned one scene at a time."""
    images = sorted((im for im in model.images.values() if im.has_pose), key=lambda im: im.name)
    names = [im.name for im in images]
    counts = Counter(scene_of(n) for n in names)
    scene, count = counts.most_common(1)[0]
    per_scene = {}
    for s, _ in counts.most_common():
        own = [im for im in images if scene_of(im.name) == s]
        if len(own) < 2:
            continue
        focal = [abs(model.cameras[im.camera_id].params[0] / truth[im.name].K[0, 0] - 1) * 100 for im in own]
        rot = {im.name: im.cam_from_world().rotation.matrix() for im in own}
        pairs = [rotation_angle_deg(rot[b] @ rot[a].T, truth[b].R @ truth[a].R.T) for a, b in combinations(sorted(rot), 2)]
        # R_i = R_true_i A for the rotation A between the two worlds: A's chordal mean over the images.
        align = _nearest_rotation(sum(truth[n].R.T @ R for n, R in rot.items()))
        aligned = [rotation_angle_deg(R, truth[n].R @ align) for n, R in rot.items()]
        per_scene[s] = {"images": len(own), "focal_median": float(np.median(focal)), "focal_max": float(np.max(focal)),
                        "pair_rotation_median": float(np.median(pairs)), "rotation_median": float(np.median(aligned)),
                        "rotation_max": float(np.max(aligned))}
    return {"images": names, "scene": scene, "purity": count / len(names), "scenes": per_scene}


def placement(models: list[dict], names) -> list[str]:
    """Per scene, where its images are: how many in which model, and how many in none."""
    where = {n: k for k, m in enumerate(models) for n in m["images"]}
    out = []
    for scene in SCENES:
        own = [n for n in names if scene_of(n) == scene]
        counts = Counter(where.get(n) for n in own)
        parts = [f"{c} in model {k}" for k, c in sorted((k, c) for k, c in counts.items() if k is not None)]
        if counts.get(None):
            parts.append(f"{counts[None]} in none")
        out.append(f"{scene} ({len(own)} images): {', '.join(parts)}")
    return out


def run_threeview(folder: Path, out: Path, truth):
    t0 = time.perf_counter()
    res = sfm(folder, out, SfmOptions(verbose=False), overwrite=True)
    seconds = time.perf_counter() - t0
    reasons = {e["name"]: e["not_registered_because"] for e in res.report["images"] if not e["registered"]}
    return [score(m, truth) for m in res.models], seconds, res.stage_seconds, reasons


def run_pycolmap(folder: Path, work: Path, truth):
    """pycolmap with its defaults: (scored models, seconds per stage)."""
    import pycolmap

    db, times = work / "database.db", {}
    t0 = time.perf_counter()
    pycolmap.extract_features(db, folder)
    times["extract"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pycolmap.match_exhaustive(db)
    times["match"] = time.perf_counter() - t0
    (work / "sparse").mkdir()
    t0 = time.perf_counter()
    models = pycolmap.incremental_mapping(db, folder, work / "sparse")
    times["mapping"] = time.perf_counter() - t0
    return [score(models[k], truth) for k in sorted(models)], times


def table(method: str, models: list[dict], seconds: float, stages: dict) -> list[str]:
    rows = []
    for k, m in enumerate(models):
        for j, (scene, e) in enumerate(m["scenes"].items()):
            rows.append(f"| {method} | {k} | {len(m['images'])} | {scene} | {e['images']} | {e['focal_median']:.2f} % | "
                        f"{e['focal_max']:.2f} % | {e['pair_rotation_median']:.3f} deg | {e['rotation_median']:.3f} / "
                        f"{e['rotation_max']:.3f} deg | " + (f"{seconds:.0f} s" + (f" ({', '.join(f'{s} {v:.0f} s' for s, v in stages.items())})"
                                                                                   if k == 0 else "") if k == 0 and j == 0 else "") + " |")
    return rows


def main():
    args = list(sys.argv[1:])
    keep = None
    if "--keep" in args:
        k = args.index("--keep")
        keep = Path(args[k + 1])
        del args[k:k + 2]
    data = Path(args[0]) if args else ROOT.parent / "shared" / "data"
    provenance = f"run at commit {commit()}, {machine()} at the start"
    with tempfile.TemporaryDirectory(prefix="bench-multiscene-") as tmp:
        work = keep or Path(tmp)
        folder = Path(tmp) / "images"
        folder.mkdir()
        names, truth = gather(data, folder)
        tv, tv_seconds, stages, reasons = run_threeview(folder, work / "threeview", truth)
        print(tv, tv_seconds, flush=True)
        (work / "pycolmap").mkdir(parents=True, exist_ok=True)
        pc, pc_times = run_pycolmap(folder, work / "pycolmap", truth)
        print(pc, pc_times, flush=True)
    pc_seconds = sum(pc_times.values())
    header = ("| method | model | images in it | scene | its images | median focal error | largest focal error | "
              "median pair rotation error | rotation error after alignment, median / largest | wall time |")
    lines = ["# The three Strecha scenes in one folder", "",
             f"Written by `bench/bench_sfm_multiscene.py` on {datetime.date.today().isoformat()}, {provenance}.", "",
             f"{len(names)} images in one folder ({', '.join(SCENES)}; 3072 x 2048, names prefixed by their scene), "
             "`threeview sfm` with its defaults (features at 1536 px, one camera per image, no prior), and pycolmap "
             f"{__import__('pycolmap').__version__} with its defaults on the same folder in the same run (`extract_features`, "
             "`match_exhaustive`, `incremental_mapping`). Errors are per scene within each model, against that scene's ground truth "
             "(`bench/bench_sfm_multiscene.py` says how each is measured).", "",
             header, "|" + "---|" * (header.count("|") - 1),
             *table("threeview sfm", tv, tv_seconds, stages), *table("pycolmap", pc, pc_seconds, pc_times), ""]
    for method, models in (("threeview sfm", tv), ("pycolmap", pc)):
        lines.append(f"- {method}: {len(models)} models; " + "; ".join(placement(models, names)) + ".")
    lines.append("- fountain-P11 stands in castle-P19's courtyard: its last views see the castle's facade (fountain 0010 and "
                 "castle 0000: 375 F inliers of 640 matches at threeview's defaults), so a model holding both is right; "
                 "each scene's errors are against its own ground truth, aligned on its own.")
    for name, why in reasons.items():
        lines.append(f"- threeview sfm did not register {name}: {why}")
    lines.append(f"- wall time, threeview / pycolmap: {tv_seconds:.0f} / {pc_seconds:.0f} s ({tv_seconds / pc_seconds:.2f}x).")
    DOC.write_text("\n".join(lines) + "\n")
    print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
