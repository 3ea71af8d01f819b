"""Bad inputs tried on the pipeline and the CLI, with their outcomes: writes the table of
docs/reliability.md between its "bad-inputs" markers (with the date and commit).

Every case runs for real: the API cases call ``pipeline.reconstruct`` / ``threeview.decompose``,
the CLI cases run ``python -m threeview.cli`` in a subprocess (the disk-full case on a 64 kB
tmpfs, which needs root to mount; without it that row says so).

Run: .venv/bin/python bench/bad_inputs.py [DATA_DIR] [--write docs/reliability.md]
"""

from __future__ import annotations

import datetime
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import threeview
from threeview import pipeline

BEGIN, END = "<!-- bad-inputs:begin -->", "<!-- bad-inputs:end -->"
GREY = np.random.default_rng(0).integers(0, 255, (240, 320), dtype=np.uint8)


def api(call):
    start = time.perf_counter()
    try:
        call()
        outcome, message = "accepted", ""
    except threeview.ThreeViewError as exc:
        outcome, message = type(exc).__name__, str(exc)
    except Exception as exc:  # noqa: BLE001 - an untyped error is what this table must show
        outcome, message = f"UNTYPED {type(exc).__name__}", str(exc)
    return outcome, message, time.perf_counter() - start


def cli(*args, cwd=None):
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "threeview.cli", *map(str, args)], capture_output=True, text=True, cwd=cwd)
    lines = [line for line in proc.stderr.splitlines() if line.startswith("threeview: error")]
    message = lines[-1].removeprefix("threeview: error: ") if lines else ("Traceback" if "Traceback" in proc.stderr else "")
    return f"exit {proc.returncode}", message, time.perf_counter() - start


def cases(data: Path, tmp: Path):
    import cv2

    png = tmp / "a.png"
    cv2.imwrite(str(png), np.dstack([GREY] * 3))
    three = [png] * 3
    yield "two images", api(lambda: pipeline.reconstruct([GREY, GREY]))
    yield "an image that is None", api(lambda: pipeline.reconstruct([GREY, None, GREY]))
    yield "a float32 image", api(lambda: pipeline.reconstruct([GREY.astype(np.float32), GREY, GREY]))
    yield "a NaN image", api(lambda: pipeline.reconstruct([np.full(GREY.shape, np.nan), GREY, GREY]))
    yield "an empty image", api(lambda: pipeline.reconstruct([np.zeros((0, 0), np.uint8), GREY, GREY]))
    yield "a missing image file", api(lambda: pipeline.reconstruct(["/nonexistent.jpg", png, png]))
    yield "two masks", api(lambda: pipeline.reconstruct([GREY] * 3, masks=[GREY, GREY]))
    yield "a mask of the wrong size", api(lambda: pipeline.reconstruct([GREY] * 3, masks=GREY[:100]))
    for kw in (dict(threshold=-1), dict(n_features=-5), dict(max_size=-5), dict(focal_prior=float("inf")),
               dict(known_focal=float("nan")), dict(principal_point=(float("nan"), 1.0)), dict(known_focal=1e7)):
        yield f"reconstruct({', '.join(f'{k}={v}' for k, v in kw.items())})", api(lambda kw=kw: pipeline.reconstruct([GREY] * 3, **kw))
    F = np.array([[0, 0, 0.1], [0, 0, -1.0], [-0.1, 1.0, 0]])
    pts = np.random.default_rng(1).uniform(0, 500, (20, 2))
    yield "decompose(max_iterations=2**70)", api(lambda: threeview.decompose(F, F, F, (pts, pts), (pts, pts), (pts, pts),
                                                                             image_size=(640, 480), max_iterations=2**70))
    for option in (("--known-focal", "nan"), ("--principal-point", "nan", "1"), ("--threshold", "-1"), ("--max-size", "-5"),
                   ("--focal-prior", "inf"), ("--features", "-5")):
        yield f"`reconstruct {' '.join(option)}`", cli("reconstruct", *three, "-o", tmp / "cli-out", *option)
    strecha = data / "strecha"
    jpg = strecha / "fountain-P11" / "images" / "0001.jpg"
    if jpg.exists():
        cut = tmp / "t.jpg"
        cut.write_bytes(jpg.read_bytes()[:300_000])
        yield "a truncated JPEG (`head -c 300000 0001.jpg`)", api(lambda: pipeline.reconstruct([cut, jpg, jpg]))
        unrelated = [strecha / "fountain-P11" / "images" / "0005.jpg", strecha / "Herz-Jesus-P8" / "images" / "0003.jpg",
                     strecha / "castle-P19" / "images" / "0008.jpg"]
        yield "three images of different scenes (Strecha fountain, Herz-Jesus, castle)", api(lambda: pipeline.reconstruct(unrelated))
    used = tmp / "used"
    used.mkdir()
    (used / "points.ply").write_text("an earlier run")
    sim = ("simulate", "--trials", "3", "--sigmas", "0.5", "--no-peers")
    yield "an output folder that is not empty", cli(*sim, "-o", used)
    target = tmp / "concurrent"
    first = subprocess.Popen([sys.executable, "-m", "threeview.cli", *sim[:2], "300", *sim[3:], "-o", str(target)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not (tmp / ".concurrent.lock").exists() and first.poll() is None:
        time.sleep(0.05)
    yield "a second run into a folder being written", cli(*sim, "-o", target)
    first.wait()
    from threeview.render import corner_scene

    rendered = []
    for k, img in enumerate(corner_scene().images):
        rendered.append(tmp / f"corner{k}.png")
        cv2.imwrite(str(rendered[-1]), img)
    for size, what, command in (("64k", "`simulate`", sim),
                                ("1m", "`reconstruct` of the demo's images", ("reconstruct", *rendered, "--features", "3000"))):
        disk = tmp / f"full-{size}"
        disk.mkdir()
        label = f"a full disk ({size} tmpfs), {what}"
        if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(disk)], capture_output=True).returncode != 0:
            yield label, ("not run", "cannot mount a tmpfs without root", 0.0)
            continue
        try:
            outcome, message, seconds = cli(*command, "-o", disk / "out")
            left = sorted(p.name for p in disk.iterdir())
            yield label, (outcome, f"{message}; left on the disk: {left or 'nothing'}", seconds)
        finally:
            subprocess.run(["umount", str(disk)], check=True)


def table(rows) -> str:
    out = ["| bad input | outcome | message | seconds |", "|---|---|---|---|"]
    for what, (outcome, message, seconds) in rows:
        message = message.replace("|", "\\|").replace("\n", " ")
        out.append(f"| {what} | {outcome} | {message[:220]}{'...' if len(message) > 220 else ''} | {seconds:.2f} |")
    return "\n".join(out)


def main(argv) -> int:
    args = [a for a in argv if not a.startswith("--")]
    write = argv[argv.index("--write") + 1] if "--write" in argv else None
    if write:
        args.remove(write)
    data = Path(args[0]) if args else Path(__file__).resolve().parents[2] / "shared" / "data"
    with tempfile.TemporaryDirectory() as tmp:
        rows = list(cases(data, Path(tmp)))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    text = (f"Written by `bench/bad_inputs.py` on {stamp}, commit {commit} (threeview {threeview.__version__}); "
            "seconds: until the outcome, including the process start for the CLI rows.\n\n" + table(rows))
    print(text)
    if write:
        path = Path(write)
        doc = path.read_text()
        if BEGIN in doc:
            head, rest = doc.split(BEGIN, 1)
            doc = head + BEGIN + "\n" + text + "\n" + END + rest.split(END, 1)[1]
        else:
            doc = doc.rstrip() + f"\n\n## Bad inputs\n\n{BEGIN}\n{text}\n{END}\n"
        path.write_text(doc)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
