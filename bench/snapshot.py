"""Every command's numeric outputs on fixed inputs, written to one JSON file, and two such files
compared: the before/after check of a change that must not change behaviour.

    python bench/snapshot.py write before.json      # at the old commit
    python bench/snapshot.py write after.json       # at the new one
    python bench/snapshot.py compare before.json after.json

It runs the CLI (the interface a refactor keeps): `demo`, `reconstruct` on fountain-P11 0-1-2
(when ../shared/data is there), `batch` of two jobs, `sfm` on a rendered zoom set (one mapper
thread, so the model is deterministic), `sfm` on a rendered walk as an MJPG video and `calibrate`
of the sfm run's database. It keeps every number of each JSON report and of each COLMAP model
(cameras, poses, points), leaving out what measures the run rather than the result (times,
paths, hashes, sizes, dates). `compare` prints, for every quantity that differs, the largest
relative difference, and exits 1 when any exceeds --tolerance (default 0: bit-identical)."""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STRECHA = ROOT.parent / "shared" / "data" / "strecha" / "fountain-P11"
# Keys whose values measure the run, not its result.
VOLATILE = re.compile(r"(time|seconds|elapsed|duration|sha256|size_bytes|bytes|path|folder|date|version|created|host|cpu|load|worker)",
                      re.IGNORECASE)


def run(*args: str) -> None:
    done = subprocess.run([sys.executable, "-m", "threeview.cli", *args], capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"threeview {' '.join(args)} failed ({done.returncode}):\n{done.stderr}")


def flatten(value, prefix: str, out: dict) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            if not VOLATILE.search(str(k)):
                flatten(v, f"{prefix}.{k}", out)
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            flatten(v, f"{prefix}[{i}]", out)
    elif isinstance(value, bool) or value is None or isinstance(value, (int, float, str)):
        out[prefix] = value


def model_numbers(folder: Path, prefix: str, out: dict) -> None:
    import pycolmap

    model = pycolmap.Reconstruction(str(folder))
    for cid in sorted(model.cameras):
        out[f"{prefix}.camera{cid}"] = [float(v) for v in model.cameras[cid].params]
    for iid in sorted(model.images):
        image = model.images[iid]
        if image.has_pose:
            pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
            out[f"{prefix}.image{iid}.{image.name}"] = [float(v) for v in np.r_[pose.rotation.quat, pose.translation]]
    xyz = np.array(sorted(tuple(p.xyz) for p in model.points3D.values())).ravel()
    out[f"{prefix}.points"] = [float(v) for v in xyz]


def json_files(root: Path, prefix: str, out: dict) -> None:
    for path in sorted(root.rglob("*.json")):
        if path.name != "manifest.json":
            flatten(json.loads(path.read_text()), f"{prefix}/{path.relative_to(root)}", out)


def models(root: Path, prefix: str, out: dict) -> None:
    for cameras in sorted(root.rglob("cameras.bin")):
        model_numbers(cameras.parent, f"{prefix}/{cameras.parent.relative_to(root)}", out)


def write(path: Path) -> None:
    from threeview.render import corner_scene
    from threeview.sfm.synthetic import walk, zoom_set

    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        run("demo", "-o", str(tmp / "demo"), "--overwrite")
        json_files(tmp / "demo", "demo", out)
        models(tmp / "demo", "demo", out)

        if STRECHA.is_dir():
            images = [str(STRECHA / "images" / f"{k:04d}.jpg") for k in range(3)]
            run("reconstruct", *images, "-o", str(tmp / "fountain"), "--quiet")
            json_files(tmp / "fountain", "fountain", out)
            models(tmp / "fountain", "fountain", out)

        jobs = tmp / "jobs"
        jobs.mkdir()
        for seed in (0, 1):
            for k, image in enumerate(corner_scene(seed=seed).images):
                cv2.imwrite(str(jobs / f"s{seed}_{k}.png"), image)
        with open(tmp / "jobs.csv", "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["image0", "image1", "image2", "job"])
            for seed in (0, 1):
                writer.writerow([str(jobs / f"s{seed}_{k}.png") for k in range(3)] + [f"job{seed}"])
        run("batch", str(tmp / "jobs.csv"), "-o", str(tmp / "batch"), "--workers", "0")
        json_files(tmp / "batch", "batch", out)
        models(tmp / "batch", "batch", out)

        photos = tmp / "photos"
        photos.mkdir()
        for k, image in enumerate(zoom_set(8, (480, 360), seed=3)[0]):
            cv2.imwrite(str(photos / f"view{k:02d}.png"), image)
        run("sfm", str(photos), "-o", str(tmp / "sfm"), "--mapper-threads", "1", "--features", "3000")
        json_files(tmp / "sfm", "sfm", out)
        models(tmp / "sfm", "sfm", out)

        frames, _ = walk(12, (320, 240), seed=2)
        video = tmp / "walk.avi"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
        for frame in frames:
            writer.write(frame)
        writer.release()
        run("sfm", str(video), "-o", str(tmp / "video"), "--mapper-threads", "1", "--features", "2000")
        json_files(tmp / "video", "video", out)
        models(tmp / "video", "video", out)

        database = next((tmp / "sfm").rglob("*.db"))
        result = subprocess.run([sys.executable, "-m", "threeview.cli", "calibrate", str(database), "--dry-run"],
                                check=True, capture_output=True, text=True)
        out["calibrate.stdout"] = re.sub(r"\d+(\.\d+)? ?s\b", "", result.stdout)
    path.write_text(json.dumps(out, indent=0, sort_keys=True))
    print(f"{len(out)} quantities -> {path}")


def relative_difference(a, b) -> float:
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return math.inf
        return max((relative_difference(x, y) for x, y in zip(a, b)), default=0.0)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        if a == b or (math.isnan(a) and math.isnan(b)):
            return 0.0
        return abs(a - b) / max(abs(a), abs(b), 1e-300)
    return 0.0 if a == b else math.inf


def compare(before: Path, after: Path, tolerance: float) -> int:
    a, b = json.loads(before.read_text()), json.loads(after.read_text())
    worst = 0.0
    for key in sorted(set(a) | set(b)):
        if key not in a or key not in b:
            print(f"only in {'after' if key in b else 'before'}: {key}")
            worst = math.inf
            continue
        d = relative_difference(a[key], b[key])
        if d > tolerance:
            shown = (a[key], b[key]) if not isinstance(a[key], list) else "(arrays)"
            print(f"{key}: relative difference {d:.3g} {shown}")
        worst = max(worst, d)
    same = sum(relative_difference(a[k], b[k]) == 0 for k in set(a) & set(b))
    print(f"{len(set(a) | set(b))} quantities, {same} bit-identical, largest relative difference {worst:.3g}")
    return 0 if worst <= tolerance else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    w = sub.add_parser("write")
    w.add_argument("path", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    c.add_argument("--tolerance", type=float, default=0.0)
    args = parser.parse_args()
    if args.command == "write":
        write(args.path)
        return 0
    return compare(args.before, args.after, args.tolerance)


if __name__ == "__main__":
    sys.exit(main())
