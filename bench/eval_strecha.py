"""Three-view initialisation on Strecha triplets (i, i+1, i+2) and (i, i+2, i+4) against the
ground-truth cameras, beside the two-view baseline of each pair; before bundle adjustment.
Images at 1536 x 1024, principal point at the image centre, SIFT + threeview.find_fundamental.
Run: .venv/bin/python bench/eval_strecha.py [DATA_DIR]"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

import threeview
from threeview.datasets import read_strecha_camera
from threeview.features import detect, match
from threeview.synthetic import rotation_angle_deg
from threeview.views import PAIRS

SCALE = 0.5
# --real-focal: reject RANSAC hypotheses with imaginary two-view focal lengths.
REAL_FOCAL = "--real-focal" in sys.argv


def angle(a, b) -> float:
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b)))


def evaluate(root: Path):
    import cv2

    rows = []
    for scene_name in ("fountain-P11", "Herz-Jesus-P8"):
        scene = root / "strecha" / scene_name
        names = sorted(p.name for p in (scene / "images").glob("*.jpg"))
        cams = [read_strecha_camera(scene / "cameras" / f"{n}.camera", SCALE) for n in names]
        feats = {}

        def features(k):
            if k not in feats:
                img = cv2.imread(str(scene / "images" / names[k]), cv2.IMREAD_GRAYSCALE)
                img = cv2.resize(img, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA)
                feats[k] = detect(img, max_size=None)
            return feats[k]

        triplets = [(i, i + 1, i + 2) for i in range(len(names) - 2)] + [(i, i + 2, i + 4) for i in range(len(names) - 4)]
        for tri in triplets:
            f = [features(k) for k in tri]
            size = cams[tri[0]].size
            Fs, ms = [], []
            for i, j in PAIRS:
                m = match(f[i], f[j])
                a, b = f[i].keypoints[m[:, 0]], f[j].keypoints[m[:, 1]]
                F, mask, _ = threeview.find_fundamental(a, b, 1.0, 0.999, 10000, real_focal_check=REAL_FOCAL, image_size=size)
                Fs.append(F)
                ms.append((a[mask], b[mask]))
            truth = [cams[k] for k in tri]
            f_true = np.array([c.K[0, 0] for c in truth])
            R0, C0 = truth[0].R, -truth[0].R.T @ truth[0].t
            row = {"scene": scene_name, "triplet": tri}
            try:
                res = threeview.decompose(*Fs, *ms, image_size=size)
                row["f3"] = np.abs(res.focal_lengths - f_true) / f_true * 100
                row["R3"] = [rotation_angle_deg(res.cameras[k].R, truth[k].R @ R0.T) for k in (1, 2)]
                row["t3"] = [angle(res.cameras[k].centre, R0 @ (-truth[k].R.T @ truth[k].t - C0)) for k in (1, 2)]
                row["warn"] = "; ".join(res.warnings)
            except threeview.ThreeViewError as exc:
                row["fail3"] = str(exc)
            tv = []
            for (i, j), F, (a, b) in zip(PAIRS, Fs, ms):
                try:
                    r = threeview.two_view(F, a, b, image_size=size, cameras=(i, j))
                    tv.append(np.abs(r.focal_lengths - f_true[[i, j]]) / f_true[[i, j]] * 100)
                except threeview.ThreeViewError:
                    tv.append(None)
            row["f2"] = tv
            rows.append(row)
            print(_fmt(row), flush=True)
    return rows


def _fmt(r) -> str:
    tri = "-".join(map(str, r["triplet"]))
    if "fail3" in r:
        three = f"FAILED ({r['fail3'][:60]})"
    else:
        three = f"f err % {np.round(r['f3'], 2).tolist()}  R err deg {np.round(r['R3'], 2).tolist()}  t err deg {np.round(r['t3'], 2).tolist()}"
    two = " ".join("fail" if e is None else f"{np.max(e):.2f}" for e in r["f2"])
    return f"{r['scene']:<14} {tri:<9} three-view: {three} | two-view max f err % per pair: {two}"


def summary(rows):
    for scene in dict.fromkeys(r["scene"] for r in rows):
        sel = [r for r in rows if r["scene"] == scene]
        ok = [r for r in sel if "fail3" not in r]
        f3 = np.concatenate([r["f3"] for r in ok]) if ok else np.array([np.nan])
        f2 = np.concatenate([e for r in sel for e in r["f2"] if e is not None])
        fails2 = sum(e is None for r in sel for e in r["f2"])
        print(f"{scene}: three-view median focal error {np.median(f3):.2f} % (failed triplets {len(sel) - len(ok)}/{len(sel)}), "
              f"median R err {np.median([x for r in ok for x in r['R3']]):.3f} deg, t err {np.median([x for r in ok for x in r['t3']]):.3f} deg; "
              f"two-view median focal error {np.median(f2):.2f} % (failed pairs {fails2}/{3 * len(sel)})")


if __name__ == "__main__":
    default = os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    summary(evaluate(Path(args[0]) if args else Path(default)))
