"""Memory and wall time of a video in ``threeview sfm`` (issue 16). On the endoscopy frames
(/work/shared/data/endoscopy-sinus) written into an MJPG video as bench/eval_sfm_endoscopy.py
writes it (17 frames, 1920x1080), and on a 4x longer one (the frames forth and back: 65
frames), with the eroded mask of that benchmark:

  read        ``read_inputs`` of the video in a fresh process: the peak of tracemalloc (which
              counts numpy's arrays, the frames among them) and the process's peak resident
              memory (VmHWM) above its resident memory just before (VmRSS)
  sfm         the video run with the known intrinsics (eval_sfm_endoscopy.py's "video, known
              intrinsics"): registered frames, on the 17 frames the median consecutive rotation
              error and the trajectory error against reference_poses.txt, the process's peak
              resident memory (ru_maxrss: the whole run's, the features of every frame, which the
              matching and the COLMAP database keep, among it), wall time

With ``--baseline DIR LABEL`` (the ``python/`` folder of another checkout, e.g. main's, and a
name for it), the same measurements of that code, interleaved with this one's over
``--repeat`` rounds (the order alternating; the run on the longer video once, after them), each
in its own process: the machine is shared, so only the ratio within a round means anything
(wall and CPU time). Writes its tables into docs/sfm.md.

Run: nice -n 10 .venv/bin/python bench/bench_video_memory.py [--baseline DIR LABEL] [--repeat N] [DATA_DIR]
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sfm_strecha import ROOT, commit, replace_doc_block  # noqa: E402

#: The endoscopy frames forth and back twice: a video 65 frames long that keeps moving.
LONG_ORDER = [*range(17), *range(15, -1, -1), *range(1, 17), *range(15, -1, -1)]


def _status_kib(key: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def child_read(video: str, root: str) -> dict:
    import tracemalloc

    from eval_sfm_endoscopy import prepared

    from threeview.sfm import read_inputs

    _, mask = prepared(Path(root))
    before = _status_kib("VmRSS")
    tracemalloc.start()
    images = read_inputs(Path(video), mask=mask)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return {"tracemalloc_mb": peak / 1e6, "hwm_growth_mb": (_status_kib("VmHWM") - before) * 1024 / 1e6,
            "frames": len(images.names) + len(images.between), "keyframes": images.frame_indices}


def child_sfm(video: str, root: str, out: str) -> dict:
    import resource

    from eval_sfm_endoscopy import F_TRUE, PP_TRUE, prepared, reference, score

    from threeview.errors import ThreeViewError
    from threeview.sfm import SfmOptions, sfm

    frames, mask = prepared(Path(root))
    t0 = time.perf_counter()
    try:
        res = sfm(Path(video), Path(out), SfmOptions(clahe=True, mask=mask, camera="single", verbose=False, known_focal=F_TRUE,
                                                     principal_point=PP_TRUE))
    except ThreeViewError as e:  # the baseline stops on the longer video's repeated frames
        return {"error": f"{type(e).__name__}: {e}"}
    seconds = time.perf_counter() - t0
    usage = resource.getrusage(resource.RUSAGE_SELF)
    per_frame = res.report["frames"]
    # The reference has the 17 frames once each: scored on the 17-frame video only.
    reg, rot, traj = (score(res.model, reference(Path(root) / "reference_poses.txt"), lambda n: frames[int(n[5:11])].stem)
                      if len(per_frame) == len(frames) else (None, float("nan"), float("nan")))
    return {"seconds": seconds, "registered": res.report["frames_registered"], "frames": len(per_frame), "rotation_deg": rot,
            "trajectory_pct": traj, "keyframes": [e["frame"] for e in per_frame if e["keyframe"]],
            "maxrss_mb": usage.ru_maxrss * 1024 / 1e6, "cpu_seconds": usage.ru_utime + usage.ru_stime}


def _run_child(pythonpath: str | None, *args) -> dict:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    out = subprocess.run([sys.executable, __file__, "--child", *map(str, args)], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.splitlines()[-1])


def write_videos(root: Path, work: Path) -> dict[str, Path]:
    import cv2

    from eval_sfm_endoscopy import prepared

    frames, _ = prepared(root)
    first = cv2.imread(str(frames[0]))
    videos = {}
    for label, order in (("17 frames", range(len(frames))), ("65 frames (forth and back)", LONG_ORDER)):
        videos[label] = work / f"endoscopy_{len(order)}.avi"
        writer = cv2.VideoWriter(str(videos[label]), cv2.VideoWriter_fourcc(*"MJPG"), 10, (first.shape[1], first.shape[0]))
        for k in order:
            writer.write(cv2.imread(str(frames[k])))
        writer.release()
    return videos


def main(argv: list[str]) -> None:
    if argv[:1] == ["--child"]:
        kind, *rest = argv[1:]
        print(json.dumps(child_read(*rest) if kind == "read" else child_sfm(*rest)))
        return
    started_at = commit()
    codes = {f"this commit ({started_at})": None}
    if "--baseline" in argv:
        k = argv.index("--baseline")
        codes[argv[k + 2]] = str(Path(argv[k + 1]).resolve())
        del argv[k:k + 3]
    repeat = 1
    if "--repeat" in argv:
        k = argv.index("--repeat")
        repeat = int(argv[k + 1])
        del argv[k:k + 2]
    root = (Path(argv[0]) if argv else ROOT.parent / "shared" / "data") / "endoscopy-sinus"
    reads, runs = {}, {}
    with tempfile.TemporaryDirectory(prefix="bench-video-") as tmp:
        work = Path(tmp)
        videos = write_videos(root, work)
        # Each round: every code's reading of both videos, then its run on the 17 frames, the
        # codes' runs next to each other (their ratio is the comparison); the longer run once,
        # after the rounds (its memory, not its time, is the point).
        jobs = [job for r in range(repeat) for job in [*((r, v, "read") for v in videos), (r, "17 frames", "sfm")]]
        jobs.append((repeat, "65 frames (forth and back)", "sfm"))
        for r, video_label, kind in jobs:
            order = list(codes.items()) if r % 2 == 0 else list(codes.items())[::-1]
            for label, path in order:
                if kind == "read":
                    reads.setdefault((label, video_label), []).append(_run_child(path, "read", videos[video_label], root))
                    continue
                out = work / f"out{r}_{list(codes).index(label)}"
                runs.setdefault((label, video_label), []).append(_run_child(path, "sfm", videos[video_label], root, out))
                shutil.rmtree(out, ignore_errors=True)  # its frames: up to 65 PNG files of 1920x1080
                print(label, video_label, runs[(label, video_label)][-1], file=sys.stderr, flush=True)
    table = ["| code | video | frames | keyframes | read: tracemalloc peak | read: VmHWM above VmRSS before |", "|---|---|---|---|---|---|"]
    for (label, video_label), rs in reads.items():
        assert all(x["keyframes"] == rs[0]["keyframes"] for x in rs)
        table.append(f"| {label} | {video_label} | {rs[0]['frames']} | {len(rs[0]['keyframes'])} | "
                     f"{np.median([x['tracemalloc_mb'] for x in rs]):.1f} MB | {np.median([x['hwm_growth_mb'] for x in rs]):.0f} MB |")
    table += ["", f"The video run with the known intrinsics, {repeat} round(s), the codes interleaved:", "",
              "| code | video | registered | keyframes | median rotation error (consecutive) | trajectory error (% of path) "
              "| peak resident memory (median) | wall time (median) | CPU time (median) |", "|---|---|---|---|---|---|---|---|---|"]
    for (label, video_label), rs in runs.items():
        if "error" in rs[0]:
            table.append(f"| {label} | {video_label} | stops: {rs[0]['error'].splitlines()[0]} | | | | | | |")
            continue
        assert all(x["keyframes"] == rs[0]["keyframes"] and x["registered"] == rs[0]["registered"] for x in rs)
        scored = np.isfinite(rs[0]["rotation_deg"])
        errors = f"{rs[0]['rotation_deg']:.3f} deg | {rs[0]['trajectory_pct']:.2f} %" if scored else "not scored (frames repeat) | "
        table.append(f"| {label} | {video_label} | {rs[0]['registered']}/{rs[0]['frames']} | {', '.join(map(str, rs[0]['keyframes']))} | "
                     f"{errors} | {np.median([x['maxrss_mb'] for x in rs]):.0f} MB | {np.median([x['seconds'] for x in rs]):.1f} s | "
                     f"{np.median([x['cpu_seconds'] for x in rs]):.1f} s |")
    if len(codes) == 2:
        a, b = codes
        ra, rb = runs[(a, "17 frames")], runs[(b, "17 frames")]
        for what, key in (("Wall", "seconds"), ("CPU", "cpu_seconds")):
            ratios = [x[key] / y[key] for x, y in zip(ra, rb)]
            table += ["", f"{what} time on the 17 frames, {a} / {b}, per round: {', '.join(f'{q:.2f}' for q in ratios)} "
                          f"(median {np.median(ratios):.2f})."]
    print("\n".join(table))
    replace_doc_block("bench_video_memory", table, f"run at commit {started_at}")


if __name__ == "__main__":
    main(sys.argv[1:])
