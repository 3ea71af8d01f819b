"""The self-calibration's verdict measured on random worlds (issue 29): how often a focal
length called *determined* is wrong, and how many of the identifiable cameras it covers.

For each seed, ``threeview.worlds.make_world`` draws a world (scene, path, focal lengths,
image size, noise, outliers; the matches of every pair). Then what ``threeview sfm`` does,
without images and pycolmap: a robust F per pair (``threeview.find_fundamental``, the view
graph's settings and edge rule), the strongest triplets per image (``select_triplets``), each
through the robust initialiser (``initialise_triplet``; no descriptors, so no transfer
matching), and per image ``self_calibrate`` over the triplets. The truth's identifiability
(``threeview.worlds.identifiability``, the Cramer-Rao bound of each triplet's focal lengths)
is recorded beside each verdict.

    python bench/verdict_random.py                       # quick: 10 worlds
    python bench/verdict_random.py --worlds 150 --jobs 2 --write   # docs/verdict_random.md
    python bench/verdict_random.py --seeds 1234 --verbose          # replay one world

Writes ``docs/verdict_random.md`` with ``--write`` and the raw records with ``--json FILE``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from threeview.sfm.triplets import PER_IMAGE
from threeview.sfm.without_images import self_calibrate_world
from threeview.worlds import DETERMINABLE_STD, IDENTIFIABLE_STD, PATH_KINDS, SCENE_KINDS, identifiability, make_world

ROOT = Path(__file__).resolve().parents[1]
WRONG = 0.02  # a determined focal length further off than this is wrong
CLOSE = 0.01  # ... and within this it is right (coverage)
FOCAL_BINS = ((0.4, 0.7), (0.7, 1.2), (1.2, 2.0), (2.0, 3.01))


def focal_bin(factor: float) -> str:
    for lo, hi in FOCAL_BINS:
        if lo <= factor < hi:
            return f"{lo:.1f}-{min(hi, 3.0):.1f}"
    return "other"


def add_track_bounds(wd: dict) -> dict:
    """Records of a run before the track bound: the bound of its triplets (same world, same triplets)."""
    world = make_world(wd["seed"])
    best = np.full(world.n_cameras, np.inf)
    for t in wd["triplets"]:
        if "crb_track_std" not in t:
            idf = identifiability(world, tuple(t["views"]), tracks=True)
            t["crb_track_std"] = [float(x) for x in idf.track_std]
        for k, v in enumerate(t["views"]):
            best[v] = min(best[v], t["crb_track_std"][k])
    for c in wd["cameras"]:
        c["crb_track_std"] = float(best[c["camera"]])
        c["identifiable_tracks"] = bool(best[c["camera"]] < IDENTIFIABLE_STD)
    return wd


def run_world(seed: int, per_image: int | None = PER_IMAGE) -> dict:
    t0 = time.perf_counter()
    world = make_world(seed)
    w = world.image_size[0]
    truth = world.focal_lengths
    graph, selected, estimates, cals = self_calibrate_world(world, per_image)
    trip_rows = []
    best_std = np.full(world.n_cameras, np.inf)  # per camera: the smallest bound over its triplets
    best_sep = np.full(world.n_cameras, np.inf)
    best_track = np.full(world.n_cameras, np.inf)
    for (views, strength), est in zip(selected, estimates):
        idf = identifiability(world, views, tracks=True)
        for k, v in enumerate(views):
            best_std[v] = min(best_std[v], idf.focal_std[k])
            best_sep[v] = min(best_sep[v], idf.separate_std[k])
            best_track[v] = min(best_track[v], idf.track_std[k])
        errors = None if est.focal_lengths is None else [float(est.focal_lengths[k] / truth[v] - 1) for k, v in enumerate(views)]
        trip_rows.append({"views": list(views), "strength": int(strength), "reliable": bool(est.reliable), "error": est.error,
                          "focal_error": errors, "focal_lengths": None if est.focal_lengths is None else list(est.focal_lengths),
                          "focal_std": None if est.focal_std is None else list(est.focal_std),
                          "ambiguity": None if est.ambiguity is None else list(est.ambiguity),
                          "min_centre_angle_deg": est.min_centre_angle_deg,
                          "pair_angle_deg": None if est.pair_angle_deg is None else list(est.pair_angle_deg),
                          "crb_std": [float(x) for x in idf.focal_std], "crb_separate_std": [float(x) for x in idf.separate_std],
                          "crb_track_std": [float(x) for x in idf.track_std],
                          "identifiable": [bool(x) for x in idf.identifiable], "pairs_used": list(idf.pairs_used),
                          "reasons": list(est.reasons)})
    cam_rows = []
    for v, cal in enumerate(cals):
        err = None if cal.focal_length is None else float(cal.focal_length / truth[v] - 1)
        cam_rows.append({"camera": v, "true_focal": float(truth[v]), "factor": float(truth[v] / w), "focal": cal.focal_length,
                         "rel_std": cal.rel_std, "determined": bool(cal.determined), "error": err,
                         "crb_std": float(best_std[v]), "crb_separate_std": float(best_sep[v]),
                         "crb_track_std": float(best_track[v]), "identifiable_tracks": bool(best_track[v] < IDENTIFIABLE_STD),
                         "identifiable": bool(best_std[v] < IDENTIFIABLE_STD),
                         "triplets": len(cal.estimates), "used": sum(e.used for e in cal.estimates),
                         "reliable_used": sum(e.used and e.reliable for e in cal.estimates), "statement": cal.statement})
    return {"seed": seed, "describe": world.describe(), "scene": world.scene, "path": world.path, "focal_mode": world.focal_mode,
            "image_size": list(world.image_size), "noise_px": world.noise_px, "outlier_share": world.outlier_share,
            "n_cameras": world.n_cameras, "edges": len(graph.edges), "triplets": trip_rows, "cameras": cam_rows,
            "seconds": time.perf_counter() - t0}


# ---- tables ----

def _pct(n: int, d: int) -> str:
    return "-" if d == 0 else f"{100 * n / d:.1f} %"


def triplet_table(worlds) -> list[str]:
    rows = defaultdict(lambda: [0, 0, 0, 0, 0])  # estimates, > 2 %, within 1 %, identifiable, identifiable > 2 %
    failed = 0
    for wd in worlds:
        for t in wd["triplets"]:
            if t["focal_error"] is None:
                failed += 1
                continue
            for e, ident in zip(t["focal_error"], t["identifiable"]):
                for key in (("reliable" if t["reliable"] else "unreliable"), "all"):
                    r = rows[key]
                    r[0] += 1
                    r[1] += abs(e) > WRONG
                    r[2] += abs(e) <= CLOSE
                    r[3] += ident
                    r[4] += ident and abs(e) > WRONG
    out = ["| triplet verdict | focal estimates | > 2 % wrong | within 1 % | identifiable (truth) | identifiable, > 2 % wrong |",
           "|---|---:|---:|---:|---:|---:|"]
    for key in ("reliable", "unreliable", "all"):
        r = rows[key]
        out.append(f"| {key} | {r[0]} | {r[1]} ({_pct(r[1], r[0])}) | {_pct(r[2], r[0])} | {r[3]} ({_pct(r[3], r[0])}) | "
                   f"{r[4]} ({_pct(r[4], r[3])}) |")
    out.append(f"\n{failed} triplet initialisations raised an error (no estimate).")
    return out


def determinable(c: dict, key: str = "crb_std") -> bool:
    """The truth's bound allows a correct solver within 2 % at four sigma (``DETERMINABLE_STD``)."""
    return c[key] < DETERMINABLE_STD


def camera_stats(cams) -> dict:
    det = [c for c in cams if c["determined"]]
    ident = [c for c in cams if c["identifiable"]]
    able = [c for c in cams if determinable(c)]
    able_t = [c for c in cams if "crb_track_std" in c and determinable(c, "crb_track_std")]
    return {"cameras": len(cams), "determined": len(det),
            "wrong": sum(abs(c["error"]) > WRONG for c in det),
            "within1": sum(abs(c["error"]) <= CLOSE for c in det),
            "able": len(able), "able_det": sum(c["determined"] for c in able),
            "able_t": len(able_t), "able_t_det": sum(c["determined"] for c in able_t),
            "identifiable": len(ident), "ident_det": sum(c["determined"] for c in ident),
            "ident_det_within1": sum(c["determined"] and abs(c["error"]) <= CLOSE for c in ident),
            "nonident_det": sum(c["determined"] and not c["identifiable"] for c in cams),
            "ident_t": sum(c.get("identifiable_tracks", False) for c in cams),
            "ident_t_det": sum(c.get("identifiable_tracks", False) and c["determined"] for c in cams)}


def camera_table(groups: dict[str, list], title: str) -> list[str]:
    out = [f"| {title} | cameras | determined | determined, > 2 % wrong (target 0) | determined, within 1 % | "
           "determinable (truth bound < 0.5 %) | coverage: determinable called determined (target >= 80 %) | "
           "determinable with tracks | coverage with tracks | identifiable (bound < 1 %) | identifiable called determined | "
           "determined though not identifiable |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for key, cams in groups.items():
        s = camera_stats(cams)
        out.append(f"| {key} | {s['cameras']} | {s['determined']} | {s['wrong']} ({_pct(s['wrong'], s['determined'])}) | "
                   f"{_pct(s['within1'], s['determined'])} | {s['able']} ({_pct(s['able'], s['cameras'])}) | "
                   f"{s['able_det']} ({_pct(s['able_det'], s['able'])}) | {s['able_t']} | {_pct(s['able_t_det'], s['able_t'])} | "
                   f"{s['identifiable']} ({_pct(s['identifiable'], s['cameras'])}) | {_pct(s['ident_det'], s['identifiable'])} | "
                   f"{s['nonident_det']} |")
    return out


def honesty_table(worlds) -> list[str]:
    """Whether the stated standard deviations are honest: |error| / stated std (a z-score; for
    an honest Gaussian std the median is 0.67 and 4.6 % are above 2) and the stated std against
    the truth's Cramer-Rao bound (an efficient estimator's std; the ratio below 1 is
    overconfidence)."""
    def row(name, z, ratio):
        z, ratio = np.asarray(z, float), np.asarray(ratio, float)
        z, ratio = z[np.isfinite(z)], ratio[np.isfinite(ratio) & (ratio > 0)]
        if not len(z):
            return f"| {name} | 0 | - | - | - | - |"
        med_r = f"{np.median(ratio):.2f}" if len(ratio) else "-"
        return (f"| {name} | {len(z)} | {np.median(z):.2f} | {100 * np.mean(z > 2):.1f} % | {100 * np.mean(z > 5):.1f} % | "
                f"{med_r} |")
    rel_z, rel_r, unr_z, unr_r = [], [], [], []
    for wd in worlds:
        for t in wd["triplets"]:
            if t["focal_error"] is None or t["focal_std"] is None:
                continue
            for e, s, c in zip(t["focal_error"], t["focal_std"], t.get("crb_track_std", t["crb_std"])):
                (rel_z if t["reliable"] else unr_z).append(abs(np.log1p(e)) / s if s > 0 else np.inf)
                (rel_r if t["reliable"] else unr_r).append(s / c if np.isfinite(c) and c > 0 else np.nan)
    cams = [c for wd in worlds for c in wd["cameras"] if c["determined"]]
    cz = [abs(np.log1p(c["error"])) / c["rel_std"] for c in cams if c["rel_std"]]
    cb = [c.get("crb_track_std", c["crb_std"]) for c in cams if c["rel_std"]]
    cr = [c["rel_std"] / b if np.isfinite(b) else np.nan for c, b in zip([c for c in cams if c["rel_std"]], cb)]
    return ["| estimates | count | median \|error\| / stated std | > 2 stated std | > 5 stated std | median stated std / CRB std (with tracks) |",
            "|---|---:|---:|---:|---:|---:|",
            row("reliable triplets' focal lengths (Gauss-Newton std)", rel_z, rel_r),
            row("unreliable triplets' focal lengths", unr_z, unr_r),
            row("determined cameras (combined std; CRB of the best triplet)", cz, cr)]


def rules_table(worlds) -> list[str]:
    """Diagnostic (measured on these same records, so not a validated fix): what stricter
    rules on top of today's ``determined`` would have called."""
    cams = [c for wd in worlds for c in wd["cameras"]]
    ident = [c for c in cams if c["identifiable"]]
    rules = {
        "today (combined std <= OPTIONS['focal_std'] = 5 %, and one reliable or two agreeing estimates)": lambda c: True,
        "and at least one reliable triplet among the estimates used": lambda c: c["reliable_used"] >= 1,
        "and combined std <= 1 %": lambda c: c["rel_std"] <= 0.01,
        "and combined std x sqrt(estimates used) <= 2 % (no credit for correlated triplets)":
            lambda c: c["rel_std"] * np.sqrt(max(1, c["used"])) <= 0.02,
        "and combined std x sqrt(estimates used) <= 1 %": lambda c: c["rel_std"] * np.sqrt(max(1, c["used"])) <= 0.01,
    }
    out = ["| rule | determined | > 2 % wrong | coverage of identifiable |", "|---|---:|---:|---:|"]
    for name, ok in rules.items():
        det = [c for c in cams if c["determined"] and ok(c)]
        out.append(f"| {name} | {len(det)} | {sum(abs(c['error']) > WRONG for c in det)} | "
                   f"{_pct(sum(c['determined'] and ok(c) for c in ident), len(ident))} |")
    by = defaultdict(lambda: [0, 0])
    for c in cams:
        if c["determined"]:
            k = min(c["reliable_used"], 3)
            by[k][0] += 1
            by[k][1] += abs(c["error"]) > WRONG
    out += ["", "Determined cameras by the number of reliable triplet estimates they used: "
            + "; ".join(f"{k if k < 3 else '3 or more'}: {n} determined, {w} wrong ({_pct(w, n)})" for k, (n, w) in sorted(by.items())) + "."]
    rel = [(t["focal_error"][k], t.get("crb_track_std", t["crb_std"])[k]) for wd in worlds for t in wd["triplets"]
           if t["focal_error"] and t["reliable"] for k in range(3)]
    weak = [e for e, b in rel if b >= WRONG]
    out += ["", f"Reliable triplets' focal estimates whose truth bound (with tracks) is 2 % or more, i.e. that no solver "
            f"could be sure to get within 2 %: {len(weak)} of {len(rel)}, of them {sum(abs(e) > WRONG for e in weak)} more than 2 % wrong."]
    return out


def worst_cases(worlds, n: int = 15) -> list[str]:
    wrong = [(abs(c["error"]), wd, c) for wd in worlds for c in wd["cameras"] if c["determined"] and abs(c["error"]) > WRONG]
    wrong.sort(key=lambda x: -x[0])
    out = [f"{len(wrong)} cameras called determined are more than 2 % wrong; the worst {min(n, len(wrong))}:", "",
           "| seed | camera | world | true f (x width) | error | stated std | estimates used (reliable) | CRB std (joint / separate F's / with tracks) |",
           "|---:|---:|---|---:|---:|---:|---:|---:|"]
    for _, wd, c in wrong[:n]:
        out.append(f"| {wd['seed']} | {c['camera']} | {wd['scene']} / {wd['path']}, noise {wd['noise_px']:.2f} px, "
                   f"outliers {100 * wd['outlier_share']:.0f} %, {wd['image_size'][0]}x{wd['image_size'][1]} | "
                   f"{c['true_focal']:.0f} px ({c['factor']:.2f}) | {100 * c['error']:+.1f} % | {100 * c['rel_std']:.2g} % | "
                   f"{c['used']} ({c['reliable_used']}) | {100 * c['crb_std']:.2g} % / {100 * c['crb_separate_std']:.2g} % / "
                   f"{100 * c.get('crb_track_std', np.nan):.2g} % |")
    return out


def report(worlds, seeds, elapsed: float, jobs: int, commit: str | None = None, note: str = "") -> str:
    cams = [dict(c, path=wd["path"], scene=wd["scene"], seed=wd["seed"], noise=wd["noise_px"]) for wd in worlds for c in wd["cameras"]]
    n_trip = sum(len(wd["triplets"]) for wd in worlds)
    try:
        commit = commit or subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = "?"
    cpu = sum(wd["seconds"] for wd in worlds)
    lines = [f"Generated by `bench/verdict_random.py` on {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC at commit {commit}: "
             f"{len(worlds)} worlds (seeds {min(seeds)}-{max(seeds)}), {len(cams)} cameras, {n_trip} triplets; "
             f"{elapsed:.0f} s wall on {jobs} processes, {cpu:.0f} s of worker time ({cpu / max(1, len(cams)):.2f} s per camera). {note}",
             "", "### Triplets (`reliable`, the initialiser's verdict)", "", *triplet_table(worlds), "",
             "### Cameras (`determined`, the self-calibration's verdict)", ""]
    lines += camera_table({"all": cams}, "cameras")
    lines += ["", "By path kind:", ""]
    lines += camera_table({k: [c for c in cams if c["path"] == k] for k in PATH_KINDS}, "path")
    lines += ["", "By true focal length (x image width):", ""]
    lines += camera_table({b: [c for c in cams if focal_bin(c["factor"]) == b] for b in dict.fromkeys(focal_bin(lo) for lo, _ in FOCAL_BINS)},
                          "focal")
    lines += ["", "By scene:", ""]
    lines += camera_table({k: [c for c in cams if c["scene"] == k] for k in SCENE_KINDS}, "scene")
    lines += ["", "By noise (px):", ""]
    lines += camera_table({f"{lo}-{hi}": [c for c in cams if lo <= c["noise"] < hi] for lo, hi in ((0.3, 0.6), (0.6, 1.0), (1.0, 2.01))},
                          "noise")
    lines += ["", "### Are the stated standard deviations honest?", "", *honesty_table(worlds)]
    lines += ["", "### Stricter rules, as a diagnostic", "", *rules_table(worlds)]
    lines += ["", "### Wrong determined cameras", "", *worst_cases(worlds)]
    return "\n".join(lines) + "\n"


DOC_HEAD = """# The self-calibration's verdict on random worlds (issue 29)

What `self_calibrate` calls *determined* and what the initialiser calls `reliable`, measured on
random worlds from `threeview.worlds` (not on the scenes the thresholds were tuned on), next to
what the truth says is identifiable. Produced by `bench/verdict_random.py --write`; the
numbers below the line are the script's. Replay a world with `--seeds SEED --verbose`.

## Method
- **Worlds** (`threeview.worlds.make_world(seed)`): 6-12 cameras; scene a plane with 0-15 %
  relief, a room corner (box interior), a street of two facades, or an object cloud; path an
  orbit, a forward walk along the optical axis, fixation of one point (every axis through it),
  pure-rotation stretches (stations of 2-4 views, centres 1e-4 of the distance apart), nearly
  collinear centres with varied aims, or the zoom set's mix (orbit, every third view fixating,
  forward steps); focal lengths 0.4-3 x the image width, log-uniform (half the worlds one per
  camera, a quarter all equal, a quarter stretches of 2-4 equal ones), the distance growing with
  the focal length or (30 %) fixed; image size 640x480 to 3072x2048; Gaussian noise 0.3-2 px;
  outlier matches 0-30 % between random keypoints (also clutter keypoints); a visible point
  detected with probability 0.6-0.95 per image, matched with 0.9.
- **Software** as `threeview sfm` runs it, without images and pycolmap: `find_fundamental`
  (1 px, the view graph's settings; edges by `is_edge`), `select_triplets` (4 per image),
  `initialise_triplet` (no descriptors: no transfer matching), `self_calibrate` per image.
- **Identifiability from the truth** (`threeview.worlds.identifiability`): for each selected
  triplet, the Cramer-Rao bound of its log focal lengths from the Jacobian of the noise-free
  Sampson distances of the three pairs' true matches with respect to the three log focal
  lengths and the motion (rotations and centres of cameras 1, 2; camera 0 the gauge; the
  scale a null direction), the motion eliminated by the Schur complement, at the world's noise.
  The Sampson distance is the first-order maximum-likelihood residual of a match with its 3-D
  point eliminated, so this is the smallest standard deviation any unbiased estimator from
  these matches can reach. A camera is *identifiable in a triplet* when that standard deviation
  is below 1 % (a correct solver is then within 2 % at 2 sigma), and *identifiable* when it is
  so in at least one of the triplets the software selected. Pairs whose translation direction
  is undetermined (bound above 0.05 rad: pure rotation) are left out: their matches fix a
  homography, which a method through fundamental matrices cannot use. On hand-made cases
  (`tests/test_worlds.py`): forward motion, pure translation (parallel axes) and pure rotation
  come out non-identifiable; simultaneous fixation is singular for the three F's taken
  separately (`separate_std`, the information of the paper's Eq. 5, "the Hessian becomes
  singular") but only 2-3x weaker than nearby generic aims for the joint model, whose shared
  motion ties the pairs together; collinear centres with skew axes are identifiable (they leave
  the baselines' ratio, not the focal lengths, undetermined).
- **With tracks** (`track_std`, the columns "identifiable with tracks"): the bound of bundle
  adjustment on the same matches (cameras and every point, the points eliminated), which also
  holds the trifocal information of the three-view tracks that the initialiser's refinement
  uses. It is never above the pairwise bound (on hand-made generic triplets 10-20 % below,
  under simultaneous fixation about half); forward motion and parallel axes stay singular.
  The honesty table compares the stated standard deviations with it.
- A determined camera is **wrong** when its focal length is more than 2 % off. **Coverage** is
  the share of *determinable* cameras called determined: those whose truth bound is below 0.5 %
  (`threeview.worlds.DETERMINABLE_STD`), where a correct solver is within 2 % at four sigma. At
  the 1 % of "identifiable" an efficient solver is more than 2 % off in 4.6 % of the noise draws,
  so "none wrong" and "every identifiable camera determined" would contradict each other; both
  columns are given.
- **The rule measured** (`sfm/calibration.py`): a camera's triplets are counted as one (the
  combined standard deviation is the weighted harmonic mean of their variances, inflated by
  their excess scatter, not the mean's sqrt(1 / sum w): they share the camera's pairs and their
  bias), and *determined* needs that standard deviation at most 1 % (`DETERMINED_STD`), besides
  one reliable or two agreeing estimates as before. It was chosen on seeds 1000-1149 (the rule
  before: 5 % with the count's credit, 167 of 1,026 determined cameras wrong; this rule on the
  same records: 0 of 421) and is validated below on seeds never used to choose it.

## Results
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worlds", type=int, default=10, help="number of worlds (seeds start, start+1, ...)")
    ap.add_argument("--start", type=int, default=0, help="first seed")
    ap.add_argument("--seeds", type=int, nargs="*", help="explicit seeds (instead of --worlds/--start)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--write", action="store_true", help="write docs/verdict_random.md")
    ap.add_argument("--json", type=Path, help="write the raw records here")
    ap.add_argument("--verbose", action="store_true", help="print every camera and triplet")
    ap.add_argument("--from-json", type=Path, help="tables of the records a previous run wrote with --json (no run)")
    ap.add_argument("--wall", type=float, help="with --from-json: the run's wall time (s), if its records lack it")
    ap.add_argument("--commit", help="with --from-json: the commit the records were measured at, if they lack it")
    args = ap.parse_args(argv)
    seeds = list(args.seeds) if args.seeds else list(range(args.start, args.start + args.worlds))
    t0 = time.perf_counter()
    worlds = []
    if args.from_json:
        data = json.loads(args.from_json.read_text())
        meta = data if isinstance(data, dict) else {"worlds": data, "elapsed": args.wall or float("nan"), "jobs": args.jobs}
        worlds, seeds = meta["worlds"], [wd["seed"] for wd in meta["worlds"]]
        if any("crb_track_std" not in c for wd in worlds for c in wd["cameras"]):
            with ProcessPoolExecutor(max(1, args.jobs)) as pool:
                worlds = list(pool.map(add_track_bounds, worlds))
            meta["note"] = ("The bounds with tracks were computed afterwards from the records (`--from-json`), outside "
                            "the worker time stated.")
        t0 -= meta["elapsed"]
        args.jobs = meta["jobs"]
    elif args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            for k, wd in enumerate(pool.map(run_world, seeds)):
                worlds.append(wd)
                print(f"[{k + 1}/{len(seeds)}] {wd['describe']}: {wd['seconds']:.1f} s", file=sys.stderr, flush=True)
    else:
        for k, s in enumerate(seeds):
            wd = run_world(s)
            worlds.append(wd)
            print(f"[{k + 1}/{len(seeds)}] {wd['describe']}: {wd['seconds']:.1f} s", file=sys.stderr, flush=True)
    elapsed = time.perf_counter() - t0
    if args.from_json:
        elapsed = meta["elapsed"]
    if args.verbose:
        for wd in worlds:
            print(wd["describe"])
            for t in wd["triplets"]:
                fe = None if t["focal_error"] is None else [f"{100 * e:+.1f}%" for e in t["focal_error"]]
                print(f"  triplet {t['views']} reliable={t['reliable']} err={fe} crb={[f'{100 * s:.2g}%' for s in t['crb_std']]} "
                      f"sep={[f'{100 * s:.2g}%' for s in t['crb_separate_std']]} {t['error'] or ''} {'; '.join(t['reasons'])[:200]}")
            for c in wd["cameras"]:
                e = "-" if c["error"] is None else f"{100 * c['error']:+.2f} %"
                print(f"  camera {c['camera']}: f/w {c['factor']:.2f} determined={c['determined']} err {e} "
                      f"crb {100 * c['crb_std']:.2g} % identifiable={c['identifiable']}: {c['statement']}")
    commit = meta.get("commit", args.commit) if args.from_json else None
    text = report(worlds, seeds, elapsed, args.jobs, commit, meta.get("note", "") if args.from_json else "")
    print(text)
    if args.write:
        (ROOT / "docs" / "verdict_random.md").write_text(DOC_HEAD + "\n" + text)
    if args.json:
        args.json.write_text(json.dumps({"worlds": worlds, "elapsed": elapsed, "jobs": args.jobs,
                                           "note": meta.get("note", "") if args.from_json else "",
                                           "commit": subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                                                    capture_output=True, text=True).stdout.strip()}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
