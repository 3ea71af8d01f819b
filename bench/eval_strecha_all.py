"""All Strecha triplets (i, i+1, i+2) and (i, i+2, i+4) of fountain-P11, Herz-Jesus-P8 and
castle-P19 at 1536 x 1024, five methods in one run, errors against the ground-truth cameras:

  three-view        threeview.decompose, default (sign_rule="cheirality")
  three-view paper  the paper's method exactly: decompose(..., sign_rule="paper",
                    multi_start=False, accelerate=False) (one focal start at f0, Rules 1-2)
  three-view, real-focal F   default decompose on F from find_fundamental(real_focal_check=True)
  robust            threeview.initialiser.initialise (the robust initialiser: candidates leaving
                    each pair out, scale from three-view tracks, scored by reprojection error)
  robust + BA       the same, then threeview.refine.bundle_adjust (pycolmap's Ceres adjuster) of
                    the camera model `reconstruct` uses (--camera-model; the lens's distortion
                    estimated from the three pairs first and, where visible and the model has a
                    radial term, removed from the keypoints the robust rows see, as `reconstruct` does)
  ..., same camera  the same with the user prior "one camera": Eq. (8) and a shared BA camera
  two-view          threeview.two_view (Bougnoux) on each pair's F
  poselib           poselib.estimate_shared_focal_relative_pose on each pair's raw matches
  pycolmap seed s   pycolmap.incremental_mapping of the three images (per-image SIMPLE_PINHOLE
                    cameras, no focal prior, COLMAP's own SIFT + matching + BA), random_seed
                    s = 0, 1, 2: its result varies with the seed and between runs

plus two diagnostics that use the ground truth: which triplets the ground-truth intrinsics can
solve (essential matrix with the true K on the same SIFT matches, RANSAC 1 px: every pair's
rotation error < 2 deg), and three-view on the exact F of the true cameras (same inlier matches
for the sign tests): whether a failure is the data's (noisy F) or the method's.

The threeview methods and poselib share one set of OpenCV SIFT matches per pair (the pipeline's
detect/match on the image downscaled by 2 with INTER_AREA) and threeview's robust F
(find_fundamental, 1 px, seed 0); principal point at the image centre for every method.
pycolmap runs on the same downscaled grey images (PNG), SIFT extracted once per image and pairs
matched once per scene, then one incremental reconstruction per triplet.

One scoring rule for every method (three focal errors, three rotation and three translation
errors per triplet, whatever the method):
- focal error per camera: |f - f_true| / f_true. A pairwise method estimates each camera's focal
  length twice (from the two pairs that contain it); its estimate of the camera is the mean of
  the two.
- rotation error per pair (0,1), (0,2), (1,2): angle of R_j R_i^T against the truth;
  translation error per pair: angle between the directions of camera j's centre in camera i's
  frame, estimated and true.
- FAILED = the method raised (or pycolmap did not register all three images), or any focal error
  > F_FAIL_PCT, or any pair's rotation error > R_FAIL_DEG, or any pair's translation error
  > T_FAIL_DEG.
Medians are given over all triplets (a raised triplet counts as the paper's failure values:
focal error 100 %, rotation and translation 90 deg) and over the successful triplets only.

Run: .venv/bin/python bench/eval_strecha_all.py [DATA_DIR] [--no-colmap] [--scenes a,b] [--sparse]
     [--camera-model SIMPLE_RADIAL] [--csv /tmp/threeview_strecha_all.csv] [--write-docs docs/benchmarks.md]
--write-docs replaces the section between the markers EVAL_BEGIN and EVAL_END of that file with
the tables of this run (date, commit and command included).
Caches features under /tmp/threeview-eval-cache.
"""

from __future__ import annotations

import csv
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

import threeview
from threeview.datasets import fundamental_from_cameras, read_strecha_camera
from threeview.features import CONTRAST_THRESHOLD, N_FEATURES, Features, detect, match
from threeview.lens import CAMERA_MODELS
from threeview.options import ReconstructOptions
from threeview.views import PAIRS
from threeview.synthetic import rotation_angle_deg

SCALE = 0.5
SCENES = ("fountain-P11", "Herz-Jesus-P8", "castle-P19")
CACHE = Path("/tmp/threeview-eval-cache")
#: `features.detect` settings: the defaults, or `--sparse` (OpenCV's contrast threshold, the
#: defaults before 2026-12-13). Cached features are named by them, so a change of settings
#: never reuses stale ones.
DETECT = {"n_features": N_FEATURES, "contrast_threshold": CONTRAST_THRESHOLD}
SPARSE = {"n_features": 8000, "contrast_threshold": 0.04}
#: The robust rows' camera model (--camera-model): `reconstruct`'s default.
CAMERA_MODEL = [ReconstructOptions.camera_model]


def features_tag() -> str:
    return f"sift-n{DETECT['n_features']}-ct{DETECT['contrast_threshold']}"
COLMAP_SEEDS = (0, 1, 2)
COLMAP_METHODS = tuple(f"pycolmap seed {s}" for s in COLMAP_SEEDS)
METHODS = ("robust", "robust + BA", "robust, no joint refinement", "robust + BA, no joint refinement", "robust, same camera",
           "robust + BA, same camera", "three-view", "three-view paper", "three-view, real-focal F", "two-view", "poselib",
           *COLMAP_METHODS, "GT intrinsics (E)", "three-view on true F")
# Diagnostics, not methods: they use the ground truth.
DIAGNOSTICS = ("GT intrinsics (E)", "three-view on true F")
F_FAIL_PCT = 5.0
R_FAIL_DEG = 2.0
T_FAIL_DEG = 5.0
# The robust initialiser's defaults (feature density, focal-grid restarts, transfer tracks,
# thresholds) were chosen while looking at these very triplets: no scene here is held out.
TUNED_ON = frozenset(SCENES)
TUNED_METHODS = frozenset(m for m in ("robust", "robust + BA", "robust, no joint refinement", "robust + BA, no joint refinement",
                                      "robust, same camera", "robust + BA, same camera"))
# The paper's failure values (Sec. 10) for a raised triplet in the medians over all triplets.
RAISED_F_PCT, RAISED_DEG = 100.0, 90.0
MARK_BEGIN, MARK_END = "<!-- EVAL_BEGIN (written by bench/eval_strecha_all.py --write-docs) -->", "<!-- EVAL_END -->"

def angle(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b)))


def rel_errors(R, t, truth, tri_pairs=PAIRS):
    """R[k], t[k]: cam_from_world of the triplet's three cameras (any common world frame).
    Returns the rotation and translation-direction errors of the three pairs."""
    Rerr, terr = [], []
    for i, j in tri_pairs:
        Rij = R[j] @ R[i].T
        cij = R[i] @ (-R[j].T @ t[j] + R[i].T @ t[i])  # centre of j in camera i's frame
        Tij = truth[j].R @ truth[i].R.T
        Cj, Ci = -truth[j].R.T @ truth[j].t, -truth[i].R.T @ truth[i].t
        Rerr.append(rotation_angle_deg(Rij, Tij))
        terr.append(angle(cij, truth[i].R @ (Cj - Ci)))
    return Rerr, terr


def pair_errors(Rij, tij, a, b):
    """Relative pose X_b = Rij X_a + tij against the truth of cameras a, b."""
    Tij = b.R @ a.R.T
    ttrue = b.t - Tij @ a.t
    return rotation_angle_deg(Rij, Tij), angle(tij, ttrue)


class Scene:
    def __init__(self, root: Path, name: str):
        import cv2

        self.name = name
        self.dir = root / "strecha" / name
        self.names = sorted(p.name for p in (self.dir / "images").glob("*.jpg"))
        self.cams = [read_strecha_camera(self.dir / "cameras" / f"{n}.camera", SCALE) for n in self.names]
        self.size = self.cams[0].size
        self.cache = CACHE / name
        self.png_dir = self.cache / "images"
        self.png_dir.mkdir(parents=True, exist_ok=True)
        self._feats: dict[int, Features] = {}
        self._pairs: dict[tuple[int, int], dict] = {}
        self.cv2 = cv2

    def png(self, k: int) -> str:
        return Path(self.names[k]).stem + ".png"

    def features(self, k: int) -> Features:
        if k not in self._feats:
            npz = self.cache / f"{self.names[k]}.{features_tag()}.npz"
            if npz.exists():
                d = np.load(npz)
                self._feats[k] = Features(d["kp"], d["desc"])
            else:
                img = self.cv2.imread(str(self.dir / "images" / self.names[k]), self.cv2.IMREAD_GRAYSCALE)
                img = self.cv2.resize(img, None, fx=SCALE, fy=SCALE, interpolation=self.cv2.INTER_AREA)
                if not (self.png_dir / self.png(k)).exists():
                    self.cv2.imwrite(str(self.png_dir / self.png(k)), img)
                f = detect(img, max_size=None, **DETECT)
                np.savez(npz, kp=f.keypoints, desc=f.descriptors)
                self._feats[k] = f
        return self._feats[k]

    def pair(self, i: int, j: int) -> dict:
        """Matches, robust F and the per-pair methods of images i < j (cached: pairs recur)."""
        if (i, j) in self._pairs:
            return self._pairs[(i, j)]
        import poselib

        cv2 = self.cv2
        fi, fj = self.features(i), self.features(j)
        m = match(fi, fj)
        a, b = fi.keypoints[m[:, 0]], fj.keypoints[m[:, 1]]
        F, mask, info = threeview.find_fundamental(a, b, 1.0, 0.999, 10000)
        d = {"matches": len(m), "inliers": int(info.num_inliers), "F": F, "a": a[mask], "b": b[mask], "idx": m[mask], "all_idx": m}
        # The same with RANSAC's real-focal check (hypotheses with imaginary focal lengths rejected).
        Fr, maskr, _ = threeview.find_fundamental(a, b, 1.0, 0.999, 10000, real_focal_check=True, image_size=self.size)
        d["F_real"], d["ab_real"] = Fr, (a[maskr], b[maskr])
        # Exact F of the true cameras (diagnostic: is the failure the data's or the method's?).
        d["F_true"] = fundamental_from_cameras(self.cams[i], self.cams[j])
        ci, cj = self.cams[i], self.cams[j]
        pp = np.array([(self.size[0] - 1) / 2.0, (self.size[1] - 1) / 2.0])
        # Bougnoux two-view on the same F.
        try:
            r = threeview.two_view(F, a[mask], b[mask], image_size=self.size, cameras=(i, j))
            Re, te = pair_errors(r.R, r.t, ci, cj)
            d["two-view"] = {"f": list(r.focal_lengths), "R": Re, "t": te}
        except threeview.ThreeViewError as exc:
            d["two-view"] = {"error": f"{type(exc).__name__}: {exc}"}
        # PoseLib shared focal on the raw matches (its own RANSAC, 1 px).
        try:
            ip, pinfo = poselib.estimate_shared_focal_relative_pose(a, b, pp, {"max_epipolar_error": 1.0}, {})
            f = float(ip.camera1.focal())
            if not np.isfinite(f) or f <= 0 or pinfo["num_inliers"] < 8:
                raise RuntimeError(f"no model (f={f}, inliers {pinfo['num_inliers']})")
            Re, te = pair_errors(ip.pose.R, ip.pose.t, ci, cj)
            d["poselib"] = {"f": [f, f], "R": Re, "t": te}
        except Exception as exc:  # noqa: BLE001 - a peer failing is a result
            d["poselib"] = {"error": f"{type(exc).__name__}: {exc}"}
        # Ground-truth intrinsics: essential matrix from the same raw matches.
        K = ci.K
        E, emask = cv2.findEssentialMat(a, b, K, cv2.RANSAC, 0.999, 1.0)
        if E is None or E.shape != (3, 3):
            d["gt"] = {"error": "findEssentialMat: no model"}
        else:
            _, Rg, tg, _ = cv2.recoverPose(E, a, b, K, mask=emask)
            Re, te = pair_errors(Rg, tg.ravel(), ci, cj)
            d["gt"] = {"R": Re, "t": te}
        self._pairs[(i, j)] = d
        return d


def true_angle(sc: Scene, tri) -> float:
    """Smallest angle of the triangle of the true camera centres (deg)."""
    C = [-sc.cams[k].R.T @ sc.cams[k].t for k in tri]
    return min(angle(C[(a + 1) % 3] - C[a], C[(a + 2) % 3] - C[a]) for a in range(3))


def three_view_row(sc: Scene, tri, Fs, ms, paper: bool = False):
    truth = [sc.cams[k] for k in tri]
    f_true = np.array([c.K[0, 0] for c in truth])
    exact = {"sign_rule": "paper", "multi_start": False, "accelerate": False} if paper else {}
    try:
        res = threeview.decompose(*Fs, *ms, image_size=sc.size, **exact)
    except threeview.ThreeViewError as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    R = [c.R for c in res.cameras]
    t = [c.t for c in res.cameras]
    Re, te = rel_errors(R, t, truth)
    return {"f": list(res.focal_lengths), "ferr": list(np.abs(res.focal_lengths - f_true) / f_true * 100), "R": Re, "t": te,
            "cond": res.focal.condition, "warn": "; ".join(res.warnings)}


def robust_rows(sc: Scene, tri, Fs, pr, same_camera: bool = False, refine_matches: bool = True):
    """The robust initialiser, and bundle adjustment from it (with wall times); with
    ``same_camera`` the user's "one camera" prior: Eq. (8) and one shared camera in BA."""
    from threeview.initialiser import chosen_candidate, initialise
    from threeview.pipeline import lens_of_three
    from threeview.refine import RefineOptions, bundle_adjust

    truth = [sc.cams[k] for k in tri]
    f_true = np.array([c.K[0, 0] for c in truth])
    kps = [sc.features(k).keypoints for k in tri]
    pp = [((sc.size[0] - 1) / 2.0, (sc.size[1] - 1) / 2.0)] * 3
    model = CAMERA_MODEL[0]
    lens = lens_of_three([(kps[i][p["all_idx"][:, 0]], kps[j][p["all_idx"][:, 1]]) for (i, j), p in zip(PAIRS, pr)], [sc.size] * 3, pp,
                         ReconstructOptions(camera_model=model, same_camera=same_camera))
    seen, inliers = kps, [p["idx"] for p in pr]
    if lens.applied:  # as `reconstruct`: the F's of the undistorted keypoints
        seen = [lens.estimate.undistort(k) for k in kps]
        fits = [threeview.find_fundamental(seen[i][p["all_idx"][:, 0]], seen[j][p["all_idx"][:, 1]], 1.0, 0.999, 10000)
                for (i, j), p in zip(PAIRS, pr)]
        Fs, inliers = [f[0] for f in fits], [p["all_idx"][f[1]] for f, p in zip(fits, pr)]

    def row(cameras, extra):
        f = np.array([c.focal_length for c in cameras])
        Re, te = rel_errors([c.R for c in cameras], [c.t for c in cameras], truth)
        return {"f": list(f), "ferr": list(np.abs(f - f_true) / f_true * 100), "R": Re, "t": te, **extra}

    t0 = time.perf_counter()
    try:
        cams, cloud, cands = initialise(Fs, seen, inliers, image_sizes=[sc.size] * 3, principal_points=pp,
                                        focal_mode="equal-project" if same_camera else "free", matches=[p["all_idx"] for p in pr],
                                        refine_matches=refine_matches, descriptors=[sc.features(k).descriptors for k in tri])
    except threeview.ThreeViewError as exc:
        err = {"error": f"{type(exc).__name__}: {exc}", "time_s": time.perf_counter() - t0}
        return err, dict(err)
    t_init = time.perf_counter() - t0
    chosen = chosen_candidate(cands)
    reliable = cams.reliable
    init = row(cloud.cameras, {"time_s": t_init, "reliable": reliable, "chosen": chosen.label, "score": chosen.score,
                               "focal_std_pct": max(chosen.focal_std) * 100 if chosen.focal_std else None,
                               "warn": "; ".join([*cams.warnings, *([lens.doubt] if lens.doubt else [])]), "lens": lens.statement})
    t1 = time.perf_counter()
    try:
        ref = bundle_adjust(cloud, kps, [sc.size] * 3, RefineOptions(shared_camera=same_camera), camera_model=model, lens=lens)
    except threeview.ThreeViewError as exc:
        return init, {"error": f"{type(exc).__name__}: {exc}", "time_s": t_init + time.perf_counter() - t1}
    return init, row(ref.cameras, {"time_s": t_init + time.perf_counter() - t1, "rms_px": ref.final_rms_px,
                                   "distortion": [v for name, params in ref.camera_models for n, v in zip(CAMERA_MODELS[name], params)
                                                  if n not in ("f", "fx", "fy", "cx", "cy")]})


def pairwise_row(sc: Scene, tri, key: str):
    """Per-pair method on the triplet, scored like the three-view ones: each camera's focal
    length is the mean of its two pairs' estimates (three focal errors), three R/t errors.
    Any pair raising fails the triplet."""
    errors, per_camera = [], [[], [], []]
    out = {"R": [], "t": []}
    for i, j in PAIRS:
        r = sc.pair(tri[i], tri[j])[key]
        if "error" in r:
            errors.append(f"pair ({tri[i]},{tri[j]}) {r['error']}")
            continue
        for k, f in zip((i, j), r.get("f", ())):
            per_camera[k].append(f)
        out["R"].append(r["R"])
        out["t"].append(r["t"])
    if errors:
        return {"error": "; ".join(errors)}
    if all(per_camera):
        f = np.array([np.mean(v) for v in per_camera])
        f_true = np.array([sc.cams[k].K[0, 0] for k in tri])
        out["f"], out["ferr"] = list(f), list(np.abs(f - f_true) / f_true * 100)
    return out


# ---------------------------------------------------------------- pycolmap

def colmap_prepare(sc: Scene, pairs: set[tuple[int, int]]) -> dict:
    """SIFT once per image and matching of the needed pairs once per scene (database cached)."""
    import pycolmap

    for k in range(len(sc.names)):
        sc.features(k)  # writes the PNGs
    db = sc.cache / "colmap.db"
    times = {}
    if not db.exists():
        part = sc.cache / "colmap.db.partial"
        part.unlink(missing_ok=True)
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_PINHOLE"
        t0 = time.perf_counter()
        pycolmap.extract_features(part, sc.png_dir, image_names=[sc.png(k) for k in range(len(sc.names))],
                                  camera_mode=pycolmap.CameraMode.PER_IMAGE, reader_options=reader,
                                  device=pycolmap.Device.cpu)
        times["extract_s"] = time.perf_counter() - t0
        lst = sc.cache / "pairs.txt"
        lst.write_text("".join(f"{sc.png(i)} {sc.png(j)}\n" for i, j in sorted(pairs)))
        po = pycolmap.ImportedPairingOptions()
        po.match_list_path = str(lst)
        t0 = time.perf_counter()
        pycolmap.match_image_pairs(part, pairing_options=po, device=pycolmap.Device.cpu)
        times["match_s"] = time.perf_counter() - t0
        part.rename(db)
        print(f"{sc.name}: pycolmap extract {times['extract_s']:.1f} s ({len(sc.names)} images), "
              f"match {times['match_s']:.1f} s ({len(pairs)} pairs)", flush=True)
    return times


def colmap_row(sc: Scene, tri, seed: int):
    import pycolmap

    truth = [sc.cams[k] for k in tri]
    out = sc.cache / "colmap-out" / f"{'-'.join(map(str, tri))}-seed{seed}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.image_names = [sc.png(k) for k in tri]
    opts.min_model_size = 3
    opts.multiple_models = False
    opts.random_seed = seed
    opts.extract_colors = False
    t0 = time.perf_counter()
    try:
        recs = pycolmap.incremental_mapping(sc.cache / "colmap.db", sc.png_dir, out, opts)
    except Exception as exc:  # noqa: BLE001
        return {"error": f"{type(exc).__name__}: {exc}", "time_s": time.perf_counter() - t0}
    dt = time.perf_counter() - t0
    shutil.rmtree(out, ignore_errors=True)
    if not recs:
        return {"error": "no reconstruction", "time_s": dt}
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    by_name = {im.name: im for im in rec.images.values() if im.has_pose}
    missing = [k for k in tri if sc.png(k) not in by_name]
    if missing:
        return {"error": f"registered {3 - len(missing)}/3 images (missing {missing})", "time_s": dt}
    R, t, f = [], [], []
    for k in tri:
        im = by_name[sc.png(k)]
        p = im.cam_from_world()
        R.append(p.rotation.matrix())
        t.append(np.asarray(p.translation))
        f.append(float(rec.cameras[im.camera_id].params[0]))
    f = np.array(f)
    f_true = np.array([c.K[0, 0] for c in truth])
    Re, te = rel_errors(R, t, truth)
    return {"f": list(f), "ferr": list(np.abs(f - f_true) / f_true * 100), "R": Re, "t": te, "time_s": dt}


# ---------------------------------------------------------------- driver

def failed(r) -> bool:
    if "error" in r:
        return True
    return max(r.get("ferr", [0.0])) > F_FAIL_PCT or max(r["R"]) > R_FAIL_DEG or max(r["t"]) > T_FAIL_DEG


def evaluate(root: Path, scenes, with_colmap: bool, csv_path: Path):
    rows = []
    t_start = time.perf_counter()
    for name in scenes:
        sc = Scene(root, name)
        n = len(sc.names)
        triplets = [(i, i + 1, i + 2) for i in range(n - 2)] + [(i, i + 2, i + 4) for i in range(n - 4)]
        if with_colmap:
            colmap_prepare(sc, {(t[a], t[b]) for t in triplets for a, b in PAIRS})
        for tri in triplets:
            pr = [sc.pair(tri[i], tri[j]) for i, j in PAIRS]
            Fs, ms = [p["F"] for p in pr], [(p["a"], p["b"]) for p in pr]
            robust, robust_ba = robust_rows(sc, tri, Fs, pr)
            robust_sc, robust_sc_ba = robust_rows(sc, tri, Fs, pr, same_camera=True)
            robust_nr, robust_nr_ba = robust_rows(sc, tri, Fs, pr, refine_matches=False)
            res = {
                "robust": robust,
                "robust + BA": robust_ba,
                "robust, no joint refinement": robust_nr,
                "robust + BA, no joint refinement": robust_nr_ba,
                "robust, same camera": robust_sc,
                "robust + BA, same camera": robust_sc_ba,
                "three-view": three_view_row(sc, tri, Fs, ms),
                "three-view paper": three_view_row(sc, tri, Fs, ms, paper=True),
                "three-view, real-focal F": three_view_row(sc, tri, [p["F_real"] for p in pr], [p["ab_real"] for p in pr]),
                "three-view on true F": three_view_row(sc, tri, [p["F_true"] for p in pr], ms),
                "two-view": pairwise_row(sc, tri, "two-view"),
                "poselib": pairwise_row(sc, tri, "poselib"),
                "GT intrinsics (E)": pairwise_row(sc, tri, "gt"),
            }
            if with_colmap:
                for seed, m in zip(COLMAP_SEEDS, COLMAP_METHODS):
                    res[m] = colmap_row(sc, tri, seed)
            info = {"matches": "/".join(str(p["matches"]) for p in pr), "inliers": "/".join(str(p["inliers"]) for p in pr),
                    "true_min_angle_deg": round(true_angle(sc, tri), 2)}
            for m, r in res.items():
                rows.append({"scene": name, "triplet": "-".join(map(str, tri)), "method": m, **info, **r, "failed": failed(r)})
            print(_fmt(name, tri, info, res), flush=True)
    _write_csv(rows, csv_path)
    print(f"\ntotal {time.perf_counter() - t_start:.0f} s; raw rows in {csv_path}")
    return rows


def _fmt(scene, tri, info, res) -> str:
    parts = [f"{scene:<13} {'-'.join(map(str, tri)):<8} inl {info['inliers']:<14} ang {info['true_min_angle_deg']:4.1f}"]
    for m in METHODS:
        if m not in res:
            continue
        r = res[m]
        short = {"robust": "RB", "robust + BA": "RB+BA", "robust, no joint refinement": "RBnr", "robust + BA, no joint refinement": "RBnr+BA", "robust, same camera": "RBsc", "robust + BA, same camera": "RBsc+BA", "three-view": "3v", "three-view paper": "3vP", "two-view": "2v", "poselib": "PL", "GT intrinsics (E)": "GT",
                 **{m: f"CM{s}" for s, m in zip(COLMAP_SEEDS, COLMAP_METHODS)},
                 "three-view, real-focal F": "3vRF", "three-view on true F": "3vTF"}[m]
        if "error" in r:
            parts.append(f"{short}: ERR")
        else:
            fe = f"f{max(r['ferr']):.1f}%" if r.get("ferr") else ""
            parts.append(f"{short}: {fe} R{max(r['R']):.2f} t{max(r['t']):.1f}{' FAIL' if failed(r) else ''}")
    return " | ".join(parts)


def _write_csv(rows, path: Path):
    keys = ["scene", "triplet", "method", "matches", "inliers", "true_min_angle_deg", "failed", "error", "f", "ferr", "R", "t", "cond", "warn",
            "time_s", "reliable", "chosen", "score", "rms_px", "lens", "distortion"]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (";".join(f"{x:.4g}" for x in r[k]) if isinstance(r.get(k), list) else r.get(k, "")) for k in keys})


def _scored(r):
    """(focal errors %, rotation errors deg, translation errors deg) of a row; a raised row gets
    the paper's failure values so that it can enter the medians over all triplets."""
    if "error" in r:
        return [RAISED_F_PCT] * 3, [RAISED_DEG] * 3, [RAISED_DEG] * 3
    return r.get("ferr", []), r["R"], r["t"]


def _medians(sel, m):
    """'all / successful' medians of the pooled focal, rotation and translation errors."""
    def med(rows, k):
        v = [x for r in rows for x in _scored(r)[k]]
        return f"{np.median(v):.2f}" if v else "-"
    ok = [r for r in sel if not failed(r)]
    cols = [f"{med(sel, k)} / {med(ok, k)}" for k in range(3)]
    if m == "GT intrinsics (E)":
        cols[0] = "(given)"
    return cols


def summary(rows) -> str:
    lines = [f"FAILED: raised, or any camera's focal error > {F_FAIL_PCT:g} %, or any pair's rotation error > {R_FAIL_DEG:g} deg, "
             f"or any pair's translation-direction error > {T_FAIL_DEG:g} deg. Medians pool the triplets' three focal (three "
             f"rotation, three translation) errors: 'all' over every triplet (a raised one counts {RAISED_F_PCT:g} % and "
             f"{RAISED_DEG:g} deg), 'ok' over the triplets that did not fail. Scenes marked * are those the robust "
             "initialiser's defaults were tuned on (all of them: there is no held-out scene); methods marked * are the ones tuned.",
             "",
             "| scene (triplets) | method | median focal error % (all / ok) | median R err deg (all / ok) | median t err deg (all / ok) "
             "| failed triplets | of which raised | failed on GT-solvable triplets |",
             "|---|---|---|---|---|---|---|---|"]
    solvable = {(r["scene"], r["triplet"]) for r in rows if r["method"] == "GT intrinsics (E)" and not failed(r)}
    scenes = list(dict.fromkeys(r["scene"] for r in rows)) + ["all"]
    for scene in scenes:
        sel_s = [r for r in rows if scene in ("all", r["scene"])]
        ntri = len({(r["scene"], r["triplet"]) for r in sel_s})
        tuned_scene = scene in TUNED_ON or (scene == "all" and any(r["scene"] in TUNED_ON for r in sel_s))
        first = True
        for m in METHODS:
            sel = [r for r in sel_s if r["method"] == m]
            if not sel:
                continue
            label = f"{scene}{'*' if tuned_scene else ''} ({ntri})" if first else ""
            first = False
            fe, Re, te = _medians(sel, m)
            lines.append(f"| {label} | {m}{'*' if m in TUNED_METHODS else ''} | {fe} | {Re} | {te} | {sum(failed(r) for r in sel)} | "
                         f"{sum('error' in r for r in sel)} | "
                         f"{sum(failed(r) for r in sel if (r['scene'], r['triplet']) in solvable)} / {sum((r['scene'], r['triplet']) in solvable for r in sel)} |")
    lines.append("")
    spread = _colmap_spread(rows, scenes)
    if spread:
        lines += spread + [""]
    times = {m: [r["time_s"] for r in rows if r["method"] == m and "time_s" in r] for m in ("robust", "robust + BA", *COLMAP_METHODS[:1])}
    lines.append("Median wall time per triplet (matches given; pycolmap: incremental mapping on its own matches): "
                 + ", ".join(f"{m} {np.median(v):.2f} s" for m, v in times.items() if v))
    rb = [r for r in rows if r["method"] == "robust" and "error" not in r]
    flagged = [r for r in rb if r.get("reliable")]
    wrong = [r for r in flagged if failed(r)]
    lines.append(f"Robust initialiser flagged reliable on {len(flagged)} of {len(rb)} results; of those, failed by the rule above: "
                 f"{len(wrong)} ({', '.join(r['scene'] + ' ' + r['triplet'] for r in wrong) or 'none'})")
    chosen = {}
    for r in rb:
        kind = r["chosen"].split(", f=")[0].split(" f=")[0]
        chosen[kind] = chosen.get(kind, 0) + 1
    lines.append("Robust initialiser, candidate chosen: " + ", ".join(f"{k}: {v}" for k, v in sorted(chosen.items(), key=lambda kv: -kv[1])))
    lines.append("")
    lines.append("Errors raised (method, scene, triplet: message):")
    lines += [f"- {r['method']}, {r['scene']} {r['triplet']}: {r['error']}" for r in rows if "error" in r]
    return "\n".join(lines)


def _colmap_spread(rows, scenes) -> list[str]:
    """pycolmap's spread over its seeds: failures and median focal error (all triplets) per seed."""
    if not any(r["method"] in COLMAP_METHODS for r in rows):
        return []
    out = [f"pycolmap over seeds {', '.join(map(str, COLMAP_SEEDS))} (failed triplets; median focal error % over all triplets):"]
    for scene in scenes:
        per_seed = []
        for m in COLMAP_METHODS:
            sel = [r for r in rows if r["method"] == m and scene in ("all", r["scene"])]
            per_seed.append((sum(failed(r) for r in sel), float(np.median([x for r in sel for x in _scored(r)[0]]))))
        fails, meds = zip(*per_seed)
        out.append(f"- {scene}: failed {' / '.join(map(str, fails))} (spread {max(fails) - min(fails)}); "
                   f"median focal error {' / '.join(f'{v:.2f}' for v in meds)} % (spread {max(meds) - min(meds):.2f})")
    return out


def provenance() -> str:
    """Date and commit of the code that runs (taken when the run starts)."""
    import datetime
    import subprocess

    repo = Path(__file__).resolve().parents[1]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=repo, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo, capture_output=True, text=True).stdout.strip()
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return f"{stamp}, commit {commit}{' (with uncommitted changes)' if dirty else ''}"


def write_docs(path: Path, text: str, argv, seconds: float, started: str):
    """Replaces the marked section of ``path`` with this run's tables, dated and with the commit."""
    body = (f"{MARK_BEGIN}\nRun started {started}: "
            f"`python bench/eval_strecha_all.py {' '.join(argv)}` ({seconds / 60:.0f} minutes on the shared 2-core machine).\n\n"
            f"{text}\n{MARK_END}")
    doc = path.read_text()
    if MARK_BEGIN not in doc or MARK_END not in doc:
        raise SystemExit(f"--write-docs: {path} has no section marked {MARK_BEGIN!r} ... {MARK_END!r}")
    a, b = doc.index(MARK_BEGIN), doc.index(MARK_END) + len(MARK_END)
    path.write_text(doc[:a] + body + doc[b:])
    print(f"tables written into {path}")


if __name__ == "__main__":
    default = os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
    argv = sys.argv[1:]
    scenes = SCENES
    csv_path = Path("/tmp/threeview_strecha_all.csv")
    docs_path = None
    args = []
    it = iter(argv)
    for a in it:
        if a == "--scenes":
            scenes = tuple(next(it).split(","))
        elif a == "--csv":
            csv_path = Path(next(it))
        elif a == "--write-docs":
            docs_path = Path(next(it))
        elif a == "--camera-model":
            CAMERA_MODEL[0] = next(it)
        elif not a.startswith("--"):
            args.append(a)
    if "--sparse" in argv:
        DETECT.update(SPARSE)
    t_run, started = time.perf_counter(), provenance()
    rows = evaluate(Path(args[0]) if args else Path(default), scenes, "--no-colmap" not in argv, csv_path)
    text = summary(rows)
    print()
    print(text)
    if docs_path is not None:
        write_docs(docs_path, text, argv, time.perf_counter() - t_run, started)
