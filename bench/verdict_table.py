"""The robust initialiser's reliability verdict against the truth, per triplet: the 58 Strecha
triplets of bench/eval_strecha_all.py (same features, matches and robust F, principal point at
the image centre) and the sinus endoscopy triplets of bench/eval_endoscopy.py (every second
(i, i+s, i+2s), true principal point) with the focal lengths free and with the known focal
length 677.17 px.

Per triplet: the verdict, the reasons fired, the numbers behind them (three-view tracks and
their disagreeing fraction, the share of each pair's RANSAC inliers the refined cameras keep
at the refinement's 1 px threshold and within 3 px Sampson, the focal standard deviation, the
score against the pairs' own Sampson noise, the centres' triangle, the focal ambiguity) and the
true errors. One scoring rule (bench/eval_strecha_all.py): wrong = a focal error > 5 %, a
rotation error > 2 deg or a translation-direction error > 5 deg.

  --run       evaluate at the current build; the records go to
              /tmp/threeview-verdict/<commit>.json (the cameras too, to check that a verdict
              change leaves them where they were)
  --csv PATH  the per-triplet table of the run
  --write-docs docs/reliability.md --before COMMIT
              replace the section between VERDICT_BEGIN and VERDICT_END with the before/after
              tables of the run at COMMIT and of this one (both read from their JSON)

Run: nice -n 10 .venv/bin/python bench/verdict_table.py --run [--csv /tmp/verdict.csv]
     .venv/bin/python bench/verdict_table.py --write-docs docs/reliability.md --before a90dfe7
"""

from __future__ import annotations

import csv
import datetime
import json
import re
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

import threeview
from threeview.features import match, pair_fundamental
from threeview.initialiser import chosen_candidate, initialise
from threeview.views import PAIRS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_endoscopy import F_TRUE, Data  # noqa: E402
from eval_strecha_all import F_FAIL_PCT, R_FAIL_DEG, SCENES, T_FAIL_DEG, Scene, rel_errors  # noqa: E402

RUNS = Path("/tmp/threeview-verdict")
MARK_BEGIN, MARK_END = "<!-- VERDICT_BEGIN (written by bench/verdict_table.py --write-docs) -->", "<!-- VERDICT_END -->"
DATASETS = ("Strecha", "endoscopy, free focal", "endoscopy, known focal")


def commit() -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()


def kind(reason: str) -> str:
    """A reason without its numbers and explanation, so that equal kinds are counted together."""
    return re.sub(r"[-+]?\d[\d.,]*(e[-+]?\d+)?\s*%?", "#", re.split(r"[:(]", reason)[0]).strip()


def fundamental(ci, cj) -> np.ndarray:
    """F_ij of two cameras, x_j^T F x_i = 0."""
    R = cj.R @ ci.R.T
    t = cj.t - R @ ci.t
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(cj.K).T @ tx @ R @ np.linalg.inv(ci.K)


def sampson(F, a, b) -> np.ndarray:
    """Sampson distances (pixels) of matches a -> b under F."""
    xa, xb = np.c_[a, np.ones(len(a))], np.c_[b, np.ones(len(b))]
    Fa, Ftb = xa @ F.T, xb @ F
    num = np.einsum("ij,ij->i", xb, Fa)
    return np.abs(num) / np.sqrt(Fa[:, 0] ** 2 + Fa[:, 1] ** 2 + Ftb[:, 0] ** 2 + Ftb[:, 1] ** 2)


def diagnostics(cams, cloud, cands, kps, prs) -> dict:
    """The numbers behind each reason of the verdict (recomputed from the returned objects)."""
    ch = chosen_candidate(cands)
    ids = cloud.keypoint_ids
    three = np.all(ids >= 0, axis=1)
    bad = (~cloud.converged[three]) | (cloud.error_px[three] > threeview.initialiser.OPTIONS["track_outlier_px"])
    kept, within3, ratio = [], [], []
    for k, (i, j) in enumerate(PAIRS):
        before = prs[k]["idx"]
        after = {tuple(m) for m in np.asarray(ch.inlier_matches[k])} if ch.inlier_matches is not None else set()
        kept.append(float(np.mean([tuple(m) in after for m in before])) if ch.inlier_matches is not None else 1.0)
        a, b = kps[i][before[:, 0]], kps[j][before[:, 1]]
        e_ref, e_own = sampson(fundamental(cloud.cameras[i], cloud.cameras[j]), a, b), sampson(prs[k]["F"], a, b)
        within3.append(float(np.mean(e_ref <= 3.0)))
        ratio.append(float(np.sqrt(np.mean(e_ref**2) / np.mean(e_own**2))))
    own_ms = float(np.mean([np.mean(sampson(p["F"], kps[i][p["idx"][:, 0]], kps[j][p["idx"][:, 1]]) ** 2)
                            for p, (i, j) in zip(prs, PAIRS)]))
    return {"chosen": ch.label, "tracks": int(three.sum()), "track_bad": float(bad.mean()) if three.any() else None,
            "pair_kept": kept, "pair_within3": within3, "pair_rms_ratio": ratio,
            "focal_std": max(ch.focal_std) if ch.focal_std else None, "score": ch.score, "own_sampson_ms": own_ms,
            "min_centre_angle_deg": cams.min_centre_angle_deg, "baseline_conflict": bool(cams.motion.baseline_conflict)}


def record(dataset, name, tri, truth, f_true, call) -> dict:
    rec = {"dataset": dataset, "triplet": f"{name} {'-'.join(map(str, tri))}"}
    t0 = time.perf_counter()
    try:
        cams, cloud, cands = call()
    except threeview.ThreeViewError as exc:
        return {**rec, "error": f"{type(exc).__name__}: {exc}"}
    cs = cloud.cameras
    f = np.array([c.focal_length for c in cs])
    Re, te = rel_errors([c.R for c in cs], [c.t for c in cs], truth)
    ferr = float(np.max(np.abs(f - f_true) / f_true) * 100)
    wrong = ferr > F_FAIL_PCT or max(Re) > R_FAIL_DEG or max(te) > T_FAIL_DEG
    return {**rec, "reliable": bool(cams.reliable), "reasons": list(cams.warnings), "wrong": bool(wrong), "ferr_pct": ferr,
            "R_deg": float(max(Re)), "t_deg": float(max(te)), "seconds": time.perf_counter() - t0,
            "cameras": [[c.focal_length, *c.R.ravel(), *c.t] for c in cs], **diagnostics(cams, cloud, cands, call.kps, call.prs)}


class Call:
    """One initialiser call with its inputs kept for the diagnostics."""

    def __init__(self, kps, prs, **kwargs):
        self.kps, self.prs, self.kwargs = kps, prs, kwargs

    def __call__(self):
        p = self.prs
        return initialise([x["F"] for x in p], self.kps, [x["idx"] for x in p], matches=[x["all_idx"] for x in p], **self.kwargs)


def strecha_pair(sc: Scene, cache: dict, i: int, j: int) -> dict:
    """Matches and robust F as bench/eval_strecha_all.py computes them (without its peers)."""
    if (i, j) not in cache:
        fi, fj = sc.features(i), sc.features(j)
        m = match(fi, fj)
        F, mask, _ = pair_fundamental(fi, fj, m)
        cache[(i, j)] = {"F": F, "idx": m[mask], "all_idx": m}
    return cache[(i, j)]


def run(root: Path) -> list[dict]:
    out = []
    for name in SCENES:
        sc, cache = Scene(root, name), {}
        n = len(sc.names)
        pp = [((sc.size[0] - 1) / 2.0, (sc.size[1] - 1) / 2.0)] * 3
        for tri in [(i, i + 1, i + 2) for i in range(n - 2)] + [(i, i + 2, i + 4) for i in range(n - 4)]:
            prs = [strecha_pair(sc, cache, tri[a], tri[b]) for a, b in PAIRS]
            kps = [sc.features(k).keypoints for k in tri]
            call = Call(kps, prs, image_sizes=[sc.size] * 3, principal_points=pp, descriptors=[sc.features(k).descriptors for k in tri])
            truth = [sc.cams[k] for k in tri]
            out.append(record("Strecha", name, tri, truth, np.array([c.K[0, 0] for c in truth]), call))
            print(_line(out[-1]), flush=True)
    d = Data(root, max_size=1536)
    n = len(d.names)
    for tri in [(i, i + s, i + 2 * s) for s in range(1, 7) for i in range(n - 2 * s)][::2]:
        prs = [d.pair(tri[a], tri[b]) for a, b in PAIRS]
        if any("error" in p for p in prs):
            continue
        kps = [d.features(k).keypoints for k in tri]
        truth = [d.truth(k) for k in tri]
        for dataset, known in (("endoscopy, free focal", None), ("endoscopy, known focal", F_TRUE)):
            call = Call(kps, prs, image_sizes=[d.size] * 3, principal_points=[d.pp_true] * 3,
                        descriptors=[d.features(k).descriptors for k in tri], known_focal=known)
            out.append(record(dataset, "endoscopy", tri, truth, np.full(3, F_TRUE), call))
            print(_line(out[-1]), flush=True)
    return out


def _line(r: dict) -> str:
    if "error" in r:
        return f"{r['dataset']} | {r['triplet']} | {r['error']}"
    return (f"{r['dataset']} | {r['triplet']} | {'reliable' if r['reliable'] else 'UNRELIABLE'} | {'WRONG' if r['wrong'] else 'right'} "
            f"| f {r['ferr_pct']:.2f} % R {r['R_deg']:.2f} t {r['t_deg']:.2f} | tracks {r['tracks']} bad {r['track_bad']} "
            f"| kept {['%.2f' % k for k in r['pair_kept']]} within3 {['%.2f' % k for k in r['pair_within3']]} "
            f"rms ratio {['%.2f' % k for k in r['pair_rms_ratio']]} | std {r['focal_std']} | score {r['score']:.3f} own {r['own_sampson_ms']:.3f} "
            f"| angle {r['min_centre_angle_deg']:.1f} | {'; '.join(kind(x) for x in r['reasons'])}")


def write_csv(rows, path: Path) -> None:
    keys = ["dataset", "triplet", "reliable", "wrong", "ferr_pct", "R_deg", "t_deg", "tracks", "track_bad", "pair_kept", "pair_within3",
            "pair_rms_ratio", "focal_std", "score", "own_sampson_ms", "min_centre_angle_deg", "baseline_conflict", "chosen", "reasons", "error"]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("; ".join(v) if k == "reasons" else v) for k, v in r.items() if k in keys})


def counts(rows, dataset) -> dict:
    sel = [r for r in rows if r["dataset"] == dataset and "error" not in r]
    good, wrong = [r for r in sel if not r["wrong"]], [r for r in sel if r["wrong"]]
    return {"n": len(sel), "raised": sum(r["dataset"] == dataset and "error" in r for r in rows), "good": len(good),
            "good_flagged": sum(not r["reliable"] for r in good), "wrong": len(wrong),
            "wrong_reliable": sum(r["reliable"] for r in wrong)}


def reason_counts(rows, dataset, wrong: bool) -> Counter:
    return Counter(k for r in rows if r["dataset"] == dataset and "error" not in r and r["wrong"] == wrong
                   for k in {kind(x) for x in r["reasons"]})


def docs_section(before: dict, after: dict) -> str:
    b, a = before["rows"], after["rows"]
    moved = max((abs(x - y) for rb, ra in zip(b, a) if "cameras" in rb and "cameras" in ra
                 for cb, ca in zip(rb["cameras"], ra["cameras"]) for x, y in zip(cb, ca)), default=0.0)
    lines = [f"Written by `bench/verdict_table.py` on {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC from the runs "
             f"at commit {before['commit']} (before, run {before['date']}) and {after['commit']} (after, run {after['date']}); "
             f"largest change of any returned camera parameter between them: {moved:.1e}.", "",
             "| data | results (raised) | good: flagged unreliable before -> after | wrong | wrong but reliable before -> after |",
             "|---|---|---|---|---|"]
    for ds in DATASETS:
        cb, ca = counts(b, ds), counts(a, ds)
        lines.append(f"| {ds} | {ca['n']} ({ca['raised']}) | {cb['good_flagged']} of {cb['good']} -> {ca['good_flagged']} of {ca['good']} "
                     f"| {ca['wrong']} | {cb['wrong_reliable']} -> {ca['wrong_reliable']} |")
    lines += ["", "Reasons fired on good results (triplets; before -> after):", "",
              "| data | reason | before | after |", "|---|---|---|---|"]
    for ds in DATASETS:
        rb, ra = reason_counts(b, ds, False), reason_counts(a, ds, False)
        for k in sorted(set(rb) | set(ra), key=lambda k: -rb.get(k, 0)):
            lines.append(f"| {ds} | {k} | {rb.get(k, 0)} | {ra.get(k, 0)} |")
    inliers = [r for r in a if r["dataset"] == "Strecha" and "error" not in r and not r["wrong"]
               and any(kind(x).startswith("the refined cameras keep only") for x in r["reasons"])]
    lines += ["", "Right Strecha results the inlier rule flags, the worst pair's share of its RANSAC inliers kept at the "
              "refinement's 1 px and within 3 px of the refined cameras' epipolar lines: "
              + "; ".join(f"{r['triplet']} {min(r['pair_kept']):.2f} / {min(r['pair_within3']):.2f}" for r in inliers) + "."]
    trusted_wrong = [r for r in a if "error" not in r and r["wrong"] and r["reliable"]]
    lines += ["", "Wrong but reliable after the change: " + ("none" if not trusted_wrong else "; ".join(
        f"{r['triplet']} ({r['dataset']}): focal {r['ferr_pct']:.1f} %, rotation {r['R_deg']:.2f} deg, translation {r['t_deg']:.1f} deg"
        for r in trusted_wrong)) + "."]
    known = [r for r in a if r["dataset"] == "endoscopy, known focal" and "error" not in r]
    if known:
        lines += ["", f"Endoscopy with the known focal length: rotation errors {min(r['R_deg'] for r in known):.2f}-"
                  f"{max(r['R_deg'] for r in known):.2f} deg, translation-direction errors {min(r['t_deg'] for r in known):.1f}-"
                  f"{max(r['t_deg'] for r in known):.1f} deg; {sum(r['t_deg'] > T_FAIL_DEG for r in known)} of {len(known)} are wrong by "
                  "the translation rule alone."]
    return "\n".join(lines)


def write_docs(path: Path, text: str) -> None:
    doc = path.read_text()
    start, end = doc.index(MARK_BEGIN) + len(MARK_BEGIN), doc.index(MARK_END)
    path.write_text(doc[:start] + "\n" + text + "\n" + doc[end:])


def main(argv) -> int:
    opt = lambda name: argv[argv.index(name) + 1] if name in argv else None  # noqa: E731
    root = Path(__file__).resolve().parents[2] / "shared" / "data"
    if "--run" in argv:
        started = datetime.datetime.now(datetime.timezone.utc)
        rows = run(root)
        RUNS.mkdir(parents=True, exist_ok=True)
        (RUNS / f"{commit()}.json").write_text(json.dumps({"commit": commit(), "date": f"{started:%Y-%m-%d %H:%M} UTC", "rows": rows}))
        if opt("--csv"):
            write_csv(rows, Path(opt("--csv")))
        for ds in DATASETS:
            print(ds, counts(rows, ds))
    if opt("--write-docs"):
        before = json.loads((RUNS / f"{opt('--before')}.json").read_text())
        after = json.loads((RUNS / f"{commit()}.json").read_text())
        write_docs(Path(opt("--write-docs")), docs_section(before, after))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
