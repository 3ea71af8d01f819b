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
