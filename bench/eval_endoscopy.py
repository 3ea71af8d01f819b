"""Three-view initialisation on the sinus endoscopy frames (/work/shared/data/endoscopy-sinus),
the paper's hard case (mostly forward motion, ~1 deg rotation between frames, weak texture).

Triplets (i, i+s, i+2s), spacing s = 1..6, every start i. Features: threeview.features.detect() with
clahe=True (green channel, CLAHE, contrast threshold 0.02) inside the circular field of view
(mask.bmp eroded by 5 px), at the pipeline's default max_size=1536 (--full-res: 1920 x 1080;
--compare-features prints the match counts of the alternatives: CLAHE gives ~10x the matches
of plain grey SIFT, 1536 slightly more than full resolution); mutual ratio-test
matching and threeview.find_fundamental (1 px), i.e. the stages of pipeline.reconstruct(...,
masks=..., clahe=True, max_size=1536) run one by one so that pairs shared by triplets are
computed once. Per triplet: matches / inliers per pair, two-view (Bougnoux) focal lengths per
pair or why they are not real, the three-view focal lengths (free, and one shared focal length,
focal_mode="equal-project"), the Hessian condition of Eq. (5) and the warnings, and the rotation /
translation-direction errors against reference_poses.txt (relative rotations R_j R_i^T and the
direction of centre j in camera i's frame, for the pairs 01, 02, 12). Everything twice: with the
true principal point (872.1, 471.9) and with the image centre (959.5, 539.5). True focal length
677.17 px.

"failed" = raised, or a focal error > 20 % (the two-view and three-view focal lengths are the
point here; 5 % as for Strecha would fail nearly everything), or a relative rotation error
> 2 deg (the frames rotate by ~1 deg, so 2 deg is a weak bar; see the table).

Run: .venv/bin/python bench/eval_endoscopy.py [DATA_DIR] [--compare-features] [--csv PATH]
"""

from __future__ import annotations

import csv
import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

import threeview
from threeview.features import CONTRAST_THRESHOLD, N_FEATURES, Features, detect, match
from threeview.views import PAIRS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_strecha_all import pair_errors, rel_errors  # noqa: E402

F_TRUE = 677.171
F_FAIL_PCT = 20.0
R_FAIL_DEG = 2.0
CACHE = Path("/tmp/threeview-eval-cache/endoscopy")


class Pose(NamedTuple):
    R: np.ndarray  # cam_from_world
    t: np.ndarray


def quat_to_R(qx, qy, qz, qw):
    x, y, z, w = np.array([qx, qy, qz, qw]) / np.linalg.norm([qx, qy, qz, qw])
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def read_poses(path: Path) -> dict[str, Pose]:
    """reference_poses.txt: camera-to-world (X_world = R(q) X_cam + p) -> cam_from_world."""
    out = {}
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        name, *v = line.split()
        v = list(map(float, v))
        R_wc, p = quat_to_R(*v[:4]), np.array(v[4:7])
        out[name] = Pose(R_wc.T, -R_wc.T @ p)
    return out


class Data:
    def __init__(self, root: Path, clahe=True, erode=5, max_size=None):
        import cv2

        self.dir = root / "endoscopy-sinus"
        self.names = sorted(p.stem for p in (self.dir / "images").glob("*.jpg"))
        self.poses = read_poses(self.dir / "reference_poses.txt")
        fx, fy, cx, cy = map(float, (self.dir / "intrinsics.txt").read_text().split("\n")[1].split())
        self.pp_true = np.array([cx, cy])
        mask = cv2.imread(str(self.dir / "mask.bmp"), cv2.IMREAD_GRAYSCALE) > 0
        if erode:
            mask = cv2.erode(mask.astype(np.uint8), np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)) > 0
        self.mask = mask
        self.size = (mask.shape[1], mask.shape[0])
        self.pp_centre = np.array([(self.size[0] - 1) / 2.0, (self.size[1] - 1) / 2.0])
        self.opts = dict(clahe=clahe, max_size=max_size, mask=mask if erode is not None else None)
        self.tag = f"clahe{int(clahe)}-erode{erode}-max{max_size}-n{N_FEATURES}-ct{CONTRAST_THRESHOLD}"
        self._f, self._p = {}, {}
        self.cv2 = cv2

    def features(self, k) -> Features:
        if k not in self._f:
            npz = CACHE / f"{self.names[k]}.{self.tag}.npz"
            if npz.exists():
                d = np.load(npz)
                self._f[k] = Features(d["kp"], d["desc"])
            else:
                img = self.cv2.imread(str(self.dir / "images" / f"{self.names[k]}.jpg"), self.cv2.IMREAD_COLOR)
                f = detect(img, **self.opts)
                CACHE.mkdir(parents=True, exist_ok=True)
                np.savez(npz, kp=f.keypoints, desc=f.descriptors)
                self._f[k] = f
        return self._f[k]

    def pair(self, i, j):
        if (i, j) not in self._p:
            fi, fj = self.features(i), self.features(j)
            m = match(fi, fj)
            a, b = fi.keypoints[m[:, 0]], fj.keypoints[m[:, 1]]
            if len(m) < 8:
                self._p[(i, j)] = {"matches": len(m), "inliers": 0, "error": "fewer than 8 matches"}
            else:
                F, mask, info = threeview.find_fundamental(a, b, 1.0, 0.999, 10000)
                self._p[(i, j)] = {"matches": len(m), "inliers": int(info.num_inliers), "F": F, "a": a[mask], "b": b[mask],
                                   "raw": (a, b), "sampson": info.mean_sampson_px, "idx": m[mask], "all_idx": m}
        return self._p[(i, j)]

    def truth(self, k) -> Pose:
        return self.poses[self.names[k]]


def two_view_pair(d: Data, i, j, pp):
    p = d.pair(i, j)
    if "error" in p:
        return {"error": p["error"]}
    try:
        r = threeview.two_view(p["F"], p["a"], p["b"], principal_points=np.stack([pp, pp]), f0=float(max(d.size)), cameras=(i, j))
    except threeview.ThreeViewError as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    Re, te = pair_errors(r.R, r.t, d.truth(i), d.truth(j))
    return {"f": list(r.focal_lengths), "R": Re, "t": te}


_PL: dict = {}


def poselib_pair(d: Data, i, j, pp):
    key = (i, j, tuple(pp))
    if key not in _PL:
        _PL[key] = _poselib_pair(d, i, j, pp)
    return _PL[key]


def gt_pair(d: Data, i, j, pp):
    """Essential matrix with the true focal length (677.17) and principal point ``pp`` from the
    raw matches (RANSAC 1 px): how well the data and the reference poses agree at best."""
    import cv2

    p = d.pair(i, j)
    if "error" in p:
        return {"error": p["error"]}
    a, b = p["raw"]
    K = np.array([[F_TRUE, 0, pp[0]], [0, F_TRUE, pp[1]], [0, 0, 1]])
    E, m = cv2.findEssentialMat(a, b, K, cv2.RANSAC, 0.999, 1.0)
    if E is None or E.shape != (3, 3):
        return {"error": "findEssentialMat: no model"}
    _, R, t, _ = cv2.recoverPose(E, a, b, K, mask=m)
    Re, te = pair_errors(R, t.ravel(), d.truth(i), d.truth(j))
    return {"f": [F_TRUE, F_TRUE], "R": Re, "t": te}


def _poselib_pair(d: Data, i, j, pp):
    import poselib

    p = d.pair(i, j)
    if "error" in p:
        return {"error": p["error"]}
    a, b = p["raw"]
    ip, info = poselib.estimate_shared_focal_relative_pose(a, b, pp, {"max_epipolar_error": 1.0}, {})
    f = float(ip.camera1.focal())
    if not np.isfinite(f) or f <= 0:
        return {"error": f"no model (f={f})"}
    Re, te = pair_errors(ip.pose.R, ip.pose.t, d.truth(i), d.truth(j))
    return {"f": [f, f], "R": Re, "t": te}


def three_view(d: Data, tri, pp, focal_mode):
    prs = [d.pair(tri[i], tri[j]) for i, j in PAIRS]
    if any("error" in p for p in prs):
        return {"error": "; ".join(p["error"] for p in prs if "error" in p)}
    try:
        res = threeview.decompose(*[p["F"] for p in prs], *[(p["a"], p["b"]) for p in prs], image_size=d.size,
                                  principal_points=pp, f0=float(max(d.size)), focal_mode=focal_mode)
    except threeview.ThreeViewError as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    Re, te = rel_errors([c.R for c in res.cameras], [c.t for c in res.cameras], [d.truth(k) for k in tri])
    return {"f": list(res.focal_lengths), "R": Re, "t": te, "cond": res.focal.condition, "warn": "; ".join(res.warnings),
            "converged": res.motion.converged}


#: A rough user prior for the "robust, focal prior" rows: 30 % above the true focal length.
PRIOR_FACTOR = 1.3


def robust(d: Data, tri, pp, focal_prior=None):
    """threeview reconstruct's initialiser (candidates, joint refinement, transfer tracks) and its
    verdict; with ``focal_prior`` as ``threeview reconstruct --focal-prior``."""
    from threeview.initialiser import initialise

    prs = [d.pair(tri[i], tri[j]) for i, j in PAIRS]
    if any("error" in p for p in prs):
        return {"error": "; ".join(p["error"] for p in prs if "error" in p)}
    kps = [d.features(k).keypoints for k in tri]
    try:
        cams, cloud, cands = initialise([p["F"] for p in prs], kps, [p["idx"] for p in prs], image_sizes=[d.size] * 3,
                                        principal_points=[pp] * 3, matches=[p["all_idx"] for p in prs],
                                        descriptors=[d.features(k).descriptors for k in tri], focal_prior=focal_prior)
    except threeview.ThreeViewError as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    reliable, reasons = cams.reliable, list(cams.warnings)
    Re, te = rel_errors([c.R for c in cloud.cameras], [c.t for c in cloud.cameras], [d.truth(k) for k in tri])
    return {"f": [c.focal_length for c in cloud.cameras], "R": Re, "t": te, "reliable": reliable, "warn": "; ".join(reasons)}


def ferr(fs):
    return [abs(f - F_TRUE) / F_TRUE * 100 for f in fs]


def failed(r):
    return "error" in r or max(ferr(r["f"])) > F_FAIL_PCT or max(r["R"]) > R_FAIL_DEG


def compare_features(d_root):
    """Matches and inliers of the spacing-1 and spacing-4 pairs under feature settings."""
    print("| features | median matches s=1 | median inliers s=1 | median matches s=4 | median inliers s=4 |\n|---|---|---|---|---|")
    for label, kw in (("grey SIFT, no mask, 1536", dict(clahe=False, erode=None, max_size=1536)),
                      ("grey SIFT, mask, full res", dict(clahe=False, erode=5, max_size=None)),
                      ("CLAHE green, mask, 1536", dict(clahe=True, erode=5, max_size=1536)),
                      ("CLAHE green, mask, full res", dict(clahe=True, erode=5, max_size=None))):
        d = Data(d_root, **kw)
        s1 = [d.pair(i, i + 1) for i in range(0, 16, 3)]
        s4 = [d.pair(i, i + 4) for i in range(0, 13, 3)]
        print(f"| {label} | {np.median([p['matches'] for p in s1]):.0f} | {np.median([p['inliers'] for p in s1]):.0f} | "
              f"{np.median([p['matches'] for p in s4]):.0f} | {np.median([p['inliers'] for p in s4]):.0f} |", flush=True)


def evaluate(root: Path, csv_path: Path, max_size):
    d = Data(root, max_size=max_size)
    n = len(d.names)
    triplets = [(i, i + s, i + 2 * s) for s in range(1, 7) for i in range(n - 2 * s)]
    rows = []
    for pp_label, pp in (("true pp", d.pp_true), ("image centre", d.pp_centre)):
        print(f"\n### principal point: {pp_label} ({pp[0]:.1f}, {pp[1]:.1f})\n")
        print("| triplet | s | matches 01/02/12 | inliers | two-view f per pair (f_i, f_j) | three-view f | condition | R err (max) | t err (max) | equal-focal f | shared-focal PoseLib f per pair | warnings |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for tri in triplets:
            s = tri[1] - tri[0]
            prs = [d.pair(tri[i], tri[j]) for i, j in PAIRS]
            tv = [two_view_pair(d, tri[i], tri[j], pp) for i, j in PAIRS]
            pl = [poselib_pair(d, tri[i], tri[j], pp) for i, j in PAIRS]
            gt = [gt_pair(d, tri[i], tri[j], pp) for i, j in PAIRS]
            r3 = three_view(d, tri, pp, "free")
            r3e = three_view(d, tri, pp, "equal-project")
            rr = robust(d, tri, pp)
            rp = robust(d, tri, pp, focal_prior=PRIOR_FACTOR * F_TRUE)
            tv_txt = " ".join("imag." if "error" in r and "Imaginary" in r["error"] else ("err" if "error" in r else f"{r['f'][0]:.0f},{r['f'][1]:.0f}") for r in tv)
            pl_txt = " ".join("err" if "error" in r else f"{r['f'][0]:.0f}" for r in pl)
            if "error" in r3:
                three = f"FAILED: {r3['error'][:80]} | | | "
            else:
                three = (f"{', '.join(f'{f:.0f}' for f in r3['f'])} | {r3['cond']:.2g} | {max(r3['R']):.2f} | {max(r3['t']):.1f} ")
            eq = "err" if "error" in r3e else f"{r3e['f'][0]:.0f} (R {max(r3e['R']):.2f})"
            warn = "" if "error" in r3 else r3["warn"].replace("|", "/")[:90]
            print(f"| {'-'.join(map(str, tri))} | {s} | {'/'.join(str(p['matches']) for p in prs)} | {'/'.join(str(p['inliers']) for p in prs)} | "
                  f"{tv_txt} | {three}| {eq} | {pl_txt} | {warn} |", flush=True)
            base = {"pp": pp_label, "triplet": "-".join(map(str, tri)), "s": s,
                    "matches": "/".join(str(p["matches"]) for p in prs), "inliers": "/".join(str(p["inliers"]) for p in prs)}
            rows.append(base | {"method": "three-view", **r3})
            rows.append(base | {"method": "three-view equal-project", **r3e})
            rows.append(base | {"method": "robust", **rr})
            rows.append(base | {"method": "robust, focal prior", **rp})
            for (i, j), r in zip(PAIRS, tv):
                rows.append(base | {"method": f"two-view pair {tri[i]}-{tri[j]}", **r})
            for (i, j), r in zip(PAIRS, pl):
                rows.append(base | {"method": f"poselib pair {tri[i]}-{tri[j]}", **r})
            for (i, j), r in zip(PAIRS, gt):
                rows.append(base | {"method": f"true-K essential pair {tri[i]}-{tri[j]}", **r})
    keys = ["pp", "triplet", "s", "method", "matches", "inliers", "error", "f", "R", "t", "cond", "warn", "converged", "reliable"]
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (";".join(f"{x:.5g}" for x in r[k]) if isinstance(r.get(k), list) else r.get(k, "")) for k in keys})
    return rows


def summary(rows):
    print("\n| principal point | method | results (not raised) / attempts | median |f - 677| / 677 | within 5 % | within 20 % | median R err | median t err | failed |")
    print("|---|---|---|---|---|---|---|---|---|")
    for pp in ("true pp", "image centre"):
        for m, key in (("robust initialiser (threeview reconstruct)", "robust"),
                       (f"robust, --focal-prior {PRIOR_FACTOR * F_TRUE:.0f} ({PRIOR_FACTOR:g} x the truth)", "robust, focal prior"),
                       ("three-view (free)", "three-view"),
                       ("three-view equal-project", "three-view equal-project"),
                       ("two-view Bougnoux (per pair)", "two-view"), ("PoseLib shared focal (per pair)", "poselib"),
                       ("true f = 677 given: essential matrix (per pair)", "true-K essential")):
            per_triplet = m.startswith(("three", "robust"))
            sel = [r for r in rows if r["pp"] == pp and (r["method"] == key if per_triplet else r["method"].startswith(key + " pair"))]
            if not per_triplet:  # pairs recur across triplets: count each pair once
                sel = list({r["method"]: r for r in sel}.values())
            ok = [r for r in sel if "error" not in r]
            fe = [x for r in ok for x in ferr(r["f"])]
            Re = [x for r in ok for x in r["R"]] if per_triplet else [r["R"] for r in ok]
            te = [x for r in ok for x in r["t"]] if per_triplet else [r["t"] for r in ok]
            fails = sum("error" in r or max(ferr(r["f"])) > F_FAIL_PCT or np.max(r["R"]) > R_FAIL_DEG for r in sel)
            med = lambda v, u: f"{np.median(v):.2f}{u}" if len(v) else "-"  # noqa: E731
            print(f"| {pp} | {m} | {len(ok)} / {len(sel)} | {med(fe, ' %')} | {sum(x <= 5 for x in fe)} / {len(fe)} | "
                  f"{sum(x <= 20 for x in fe)} / {len(fe)} | {med(Re, ' deg')} | {med(te, ' deg')} | {fails} |")
    for pp in ("true pp", "image centre"):
        for key in ("robust", "robust, focal prior"):
            rb = [r for r in rows if r["pp"] == pp and r["method"] == key and "error" not in r]
            flagged = [r for r in rb if r["reliable"]]
            print(f"{key} ({pp}): flagged reliable {len(flagged)} of {len(rb)}, of which failed {sum(failed(r) for r in flagged)}")
    # Errors by kind.
    from collections import Counter

    for pp in ("true pp", "image centre"):
        c = Counter(r["error"].split(":")[0] for r in rows if r["pp"] == pp and r["method"] == "three-view" and "error" in r)
        print(f"three-view errors ({pp}): {dict(c)}")
        c = Counter(r["error"].split(":")[0] for r in {r["method"]: r for r in rows if r["pp"] == pp and r["method"].startswith("two-view")}.values() if "error" in r)
        print(f"two-view errors ({pp}, distinct pairs): {dict(c)}")
    ok = [r for r in rows if r["method"] == "three-view" and "error" not in r]
    if ok:
        conds = np.array([r["cond"] for r in ok])
        print(f"three-view Hessian condition: median {np.median(conds):.3g}, min {conds.min():.3g}, max {conds.max():.3g}; "
              f"with a warning: {sum(bool(r['warn']) for r in ok)} / {len(ok)}")


def by_spacing(csv_path: Path):
    """Per spacing s: three-view results, distinct pairs with real two-view focal lengths, median
    focal lengths of the peers, median translation error of the true-K essential matrix."""
    rows = list(csv.DictReader(open(csv_path)))
    print("\n| principal point | s | triplets | three-view results | distinct pairs with real two-view f | median two-view f (real pairs) "
          "| median PoseLib f | median t err, true-K essential |")
    print("|---|---|---|---|---|---|---|---|")
    for pp in ("true pp", "image centre"):
        for s in sorted({int(r["s"]) for r in rows}):
            sel = [r for r in rows if r["pp"] == pp and int(r["s"]) == s]
            tv = [r for r in sel if r["method"] == "three-view"]
            tw = {r["method"]: r for r in sel if r["method"].startswith("two-view")}
            real = [r for r in tw.values() if not r["error"]]
            fs = [float(x) for r in real for x in r["f"].split(";")]
            pl = [float(r["f"].split(";")[0]) for r in {r["method"]: r for r in sel if r["method"].startswith("poselib")}.values() if not r["error"]]
            gt = [float(r["t"]) for r in {r["method"]: r for r in sel if r["method"].startswith("true-K")}.values() if not r["error"]]
            med = lambda v: f"{np.median(v):.0f}" if v else "-"  # noqa: E731
            print(f"| {pp} | {s} | {len(tv)} | {sum(not r['error'] for r in tv)} | {len(real)} / {len(tw)} | {med(fs)} | {med(pl)} | "
                  f"{np.median(gt):.1f} deg |")


if __name__ == "__main__":
    default = os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
    argv = sys.argv[1:]
    csv_path = Path("/tmp/threeview_endoscopy.csv")
    if "--csv" in argv:
        csv_path = Path(argv[argv.index("--csv") + 1])
    args = [a for k, a in enumerate(argv) if not a.startswith("--") and (k == 0 or argv[k - 1] != "--csv")]
    root = Path(args[0]) if args else Path(default)
    t0 = time.perf_counter()
    if "--compare-features" in argv:
        compare_features(root)
    summary(evaluate(root, csv_path, None if "--full-res" in argv else 1536))
    by_spacing(csv_path)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s; raw rows in {csv_path}")
