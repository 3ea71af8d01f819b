"""The command line: `threeview demo` (the README's main command) and `threeview reconstruct`."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def run(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "threeview.cli", *args], capture_output=True, text=True, timeout=timeout)


def camera_rows(text: str, title: str):
    """Rows (camera, f_true, f_est, f_err%, rot_err_deg, centre_err) of the table after ``title``."""
    block = text.split(title, 1)[1].split("\n\n", 1)[0]
    rows = re.findall(r"^\s+(\d)\s+([\d.]+)\s+([\d.]+)\s+([+-][\d.]+)%\s+([\d.]+)d\s+([\d.]+)$", block, re.M)
    return [tuple(map(float, r)) for r in rows]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    return run("demo", "-o", str(out)), out


def test_demo_recovers_the_rendered_cameras(demo):
    proc, out = demo
    assert proc.returncode == 0, proc.stdout + proc.stderr
    refined = camera_rows(proc.stdout, "refined cameras")
    assert len(refined) == 3
    for _, f_true, f_est, _, rot, _ in refined:
        assert abs(f_est / f_true - 1) < 0.01 and rot < 0.2
    initial = camera_rows(proc.stdout, "initial cameras")
    assert len(initial) == 3
    # The fixating pair 0-2 is reported; the per-stage progress goes to stderr.
    assert "0-2" in proc.stdout and "bundle adjustment ..." in proc.stderr


def test_demo_writes_every_output_and_the_colmap_model_loads(demo):
    pycolmap = pytest.importorskip("pycolmap")
    proc, out = demo
    assert proc.returncode == 0
    for name in ("reconstruction.json", "points.ply", "points_initial.ply", "matches.png", "points_initial.png",
                 "refinement.png", "reconstruction.html", "image0.png"):
        assert (out / name).stat().st_size > 0, name
    rec = json.loads((out / "reconstruction.json").read_text())
    # The initialiser already fits the matches to ~0.2 px: BA (Cauchy loss) must keep that, not
    # necessarily lower the plain RMS it does not minimise.
    rms = rec["refined"]["reprojection_rms_px"]
    assert rms["after"] < 0.5 and rms["after"] < 1.05 * rms["before"]
    for name in ("initial", "refined", "initial-text", "refined-text"):
        model = pycolmap.Reconstruction(str(out / "colmap" / name))
        assert model.num_reg_images() == 3
        want = rec["refined"]["points"] if name.startswith("refined") else sum(rec["initial"]["points"][k] for k in ("three-view", "pair 01", "pair 02", "pair 12"))
        assert model.num_points3D() == want
    assert not list(out.rglob("*partial*"))
    assert "plotly" in (out / "reconstruction.html").read_text()[:200000]


def test_user_errors_are_one_line_without_traceback(tmp_path):
    text = tmp_path / "not-an-image.jpg"
    text.write_text("hello")
    cases = [
        (("nope.jpg", "nope.jpg", "nope.jpg"), "nope.jpg: no such file"),
        ((str(text),) * 3, "not an image file"),
    ]
    tiny = tmp_path / "tiny.png"
    import cv2

    cv2.imwrite(str(tiny), np.zeros((8, 8, 3), np.uint8))
    cases.append(((str(tiny),) * 3, "too small"))
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((200, 300, 3), 128, np.uint8))
    cases.append(((str(blank),) * 3, "matches"))
    for images, message in cases:
        proc = run("reconstruct", *images, "-o", str(tmp_path / "out"))
        assert proc.returncode == 2, proc.stderr
        assert message in proc.stderr and "Traceback" not in proc.stderr
        assert len([l for l in proc.stderr.splitlines() if l.startswith("threeview: error")]) == 1
    assert not (tmp_path / "out" / "reconstruction.json").exists()
    proc = run("reconstruct", str(blank), str(blank), str(blank), "-o", str(tmp_path / "out"), "--mask", str(tmp_path / "none.png"))
    assert proc.returncode == 2 and "invalid --mask" in proc.stderr and "Traceback" not in proc.stderr
    proc = run("reconstruct", str(blank), str(blank), str(blank), "-o", str(tmp_path / "out"), "--mask", str(tiny))
    assert proc.returncode == 2 and "does not match image 0" in proc.stderr
    for option, value in (("--features", "3"), ("--contrast-threshold", "0")):
        proc = run("reconstruct", str(blank), str(blank), str(blank), "-o", str(tmp_path / "out"), option, value)
        assert proc.returncode == 2 and f"invalid {option}" in proc.stderr and "Traceback" not in proc.stderr
    blocker = tmp_path / "file"
    blocker.write_text("")
    proc = run("reconstruct", str(blank), str(blank), str(blank), "-o", str(blocker / "sub"))
    assert proc.returncode == 2 and "cannot write" in proc.stderr and "Traceback" not in proc.stderr


def test_reconstruct_a_strecha_triplet(tmp_path):
    scene = DATA / "strecha" / "fountain-P11" / "images"
    if not scene.exists():
        if os.environ.get("CI"):
            pytest.fail(f"test data missing in CI: {scene}")
        pytest.skip(f"Strecha data not found at {scene}")
    proc = run("reconstruct", *(str(scene / f"{k:04d}.jpg") for k in (7, 8, 9)), "-o", str(tmp_path), "--max-size", "1024",
               "--compare-two-view")
    assert proc.returncode == 0, proc.stderr
    rec = json.loads((tmp_path / "reconstruction.json").read_text())
    truth = 2759.48  # ground-truth focal length, full resolution
    assert all(abs(c["focal_length"] - truth) / truth < 0.05 for c in rec["initial"]["cameras"])
    assert all(abs(c["focal_length"] - truth) / truth < 0.01 for c in rec["refined"]["cameras"]), rec["refined"]["cameras"]
    assert (tmp_path / "two_view.png").stat().st_size > 0
    assert (tmp_path / "points.ply").read_bytes().startswith(b"ply")


def test_demo_report_is_short_and_the_manifest_lists_every_file(demo):
    proc, out = demo
    assert proc.returncode == 0
    assert len(proc.stdout.splitlines()) < 40, proc.stdout  # the candidate table is behind --verbose
    assert "initialisation candidates" not in proc.stdout
    # Progress while writing, each stage line finished by its time.
    assert re.search(r"writing the COLMAP model colmap/refined \.\.\. [\d.]+ s", proc.stderr), proc.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    listed = {e["path"] for e in manifest["files"]}
    on_disk = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()} - {"manifest.json"}
    assert listed == on_disk and "colmap/refined/points3D.bin" in listed
    assert manifest["command"] == "demo" and manifest["threeview_version"]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]


def test_reconstruct_json_quiet_and_a_used_folder(demo, tmp_path):
    proc, out = demo
    images = [str(out / f"image{k}.png") for k in range(3)]
    proc = run("reconstruct", *images, "-o", str(tmp_path / "r"), "--no-refine", "--max-size", "0", "--features", "3000", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)  # stdout is the JSON summary and nothing else
    assert summary["exit_status"] == 0 and len(summary["focal_lengths"]) == 3 and summary["images"] == [Path(p).name for p in images]
    assert all(abs(f / t - 1) < 0.05 for f, t in zip(summary["focal_lengths"], (900.0, 1050.0, 1200.0)))
    assert str(tmp_path / "r" / "manifest.json") in summary["files"]
    assert not (tmp_path / "r" / "points.ply").exists()  # --no-refine: no refined outputs
    proc = run("reconstruct", *images, "-o", str(tmp_path / "r"), "--no-refine")
    assert proc.returncode == 2 and "not empty" in proc.stderr
    proc = run("reconstruct", *images, "-o", str(tmp_path / "r"), "--no-refine", "--max-size", "0", "--features", "3000", "--quiet", "--overwrite")
    assert proc.returncode == 0 and proc.stderr == "" and len(proc.stdout.splitlines()) == 1, proc.stdout + proc.stderr
    assert proc.stdout.startswith(("reliable: focal lengths", "UNRELIABLE: focal lengths"))


def test_strict_exits_with_its_own_status_when_unreliable(demo, tmp_path, monkeypatch, capsys):
    """The exit status wiring, on a prebuilt unreliable reconstruction (no computation)."""
    from dataclasses import replace

    from threeview import cli, pipeline

    from helpers import small_reconstruction

    rec = replace(small_reconstruction(), initial_reliable=False, unreliable_reasons=["a reason"])
    monkeypatch.setattr(pipeline, "reconstruct", lambda *a, **k: rec)
    images = [str(demo[1] / f"image{k}.png") for k in range(3)]
    assert cli.main(["reconstruct", *images, "-o", str(tmp_path / "a"), "--no-refine"]) == 0
    assert "UNRELIABLE" in capsys.readouterr().out
    assert cli.main(["reconstruct", *images, "-o", str(tmp_path / "b"), "--no-refine", "--strict", "--json"]) == cli.EXIT_UNRELIABLE
    summary = json.loads(capsys.readouterr().out)
    assert summary["exit_status"] == cli.EXIT_UNRELIABLE and summary["unreliable_because"] == ["a reason"] and not summary["reliable"]
    monkeypatch.setattr(pipeline, "reconstruct", lambda *a, **k: replace(rec, initial_reliable=True, unreliable_reasons=[]))
    assert cli.main(["reconstruct", *images, "-o", str(tmp_path / "c"), "--no-refine", "--strict"]) == 0


def test_interrupt_says_the_stage_did_not_finish(capsys):
    from threeview.pipeline import Stages

    with pytest.raises(KeyboardInterrupt):
        with Stages(verbose=True)("bundle adjustment"):
            raise KeyboardInterrupt
    assert capsys.readouterr().err == "  bundle adjustment ... interrupted\n"


def test_reconstruct_help_has_examples_and_the_outputs():
    proc = run("reconstruct", "--help")
    assert proc.returncode == 0
    for text in ("examples:", "threeview reconstruct a.jpg b.jpg c.jpg -o out", "outputs", "manifest.json", "colmap/refined",
                 "--overwrite", "--json", "--strict", "exit status"):
        assert text in proc.stdout, text


def test_the_package_exposes_the_pipeline():
    proc = subprocess.run([sys.executable, "-c", "import threeview; print(threeview.pipeline.reconstruct.__name__, "
                           "threeview.refine.bundle_adjust.__name__, threeview.report.to_json.__name__)"],
                          capture_output=True, text=True)
    assert proc.stdout.split() == ["reconstruct", "bundle_adjust", "to_json"], proc.stderr
