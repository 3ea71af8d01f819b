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
    assert proc.returncode == 2 and "invalid mask" in proc.stderr and "Traceback" not in proc.stderr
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
