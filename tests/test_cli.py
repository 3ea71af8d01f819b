"""The README's main command: `threeview demo`."""

import subprocess
import sys


def run(*args):
    return subprocess.run([sys.executable, "-m", "threeview.cli", *args], capture_output=True, text=True, timeout=120)


def test_demo_runs_and_compares_with_truth():
    out = run("demo")
    assert out.returncode == 0, out.stderr
    assert "three-view" in out.stdout and "two-view baseline" in out.stdout
    assert "failed" in out.stdout or "f_i est" in out.stdout


def test_demo_exact_recovers_the_truth():
    out = run("demo", "--noise", "0")
    assert out.returncode == 0, out.stderr
    rows = [line.split() for line in out.stdout.splitlines() if line.strip()[:1] in "012" and len(line.split()) == 5]
    assert len(rows) == 3
    for cam, f_true, f_est, _, _ in rows:
        assert abs(float(f_true) - float(f_est)) < 1e-6 * float(f_true)
    # The fixating pair 02 has no two-view solution on exact data.
    assert "degenerate configuration" in out.stdout


def test_user_error_gives_a_message_not_a_traceback():
    out = run("demo", "--points", "2")
    assert out.returncode != 0
    assert "Traceback" not in out.stderr and "error" in out.stderr


def test_reconstruct_a_strecha_triplet(tmp_path):
    import json
    import os
    from pathlib import Path

    import pytest

    data = Path(os.environ.get("THREEVIEW_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
    scene = data / "strecha" / "fountain-P11" / "images"
    if not scene.exists():
        if os.environ.get("CI"):
            pytest.fail(f"test data missing in CI: {scene}")
        pytest.skip(f"Strecha data not found at {scene}")
    out = run("reconstruct", *(str(scene / f"{k:04d}.jpg") for k in (7, 8, 9)), "-o", str(tmp_path), "--max-size", "1024")
    assert out.returncode == 0, out.stderr
    rec = json.loads((tmp_path / "reconstruction.json").read_text())
    focal = [c["focal_length"] for c in rec["cameras"]]
    # Ground truth 2759.5 px (full resolution); the first version has no bundle adjustment.
    assert all(abs(f - 2759.48) / 2759.48 < 0.05 for f in focal), focal
    assert (tmp_path / "points.ply").read_text().startswith("ply")
    bad = run("reconstruct", "nope.jpg", "nope.jpg", "nope.jpg", "-o", str(tmp_path))
    assert bad.returncode != 0 and "nope.jpg" in bad.stderr and "Traceback" not in bad.stderr
