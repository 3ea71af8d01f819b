"""The paper's simulation end to end on a few trials (no figure tuned to pass)."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from helpers import with_default_sigint
from threeview import _core, simulation

THREE = len(simulation.THREE_VIEW)


def test_noise_free_three_view_is_exact():
    d = _core.paper_trials(simulation.SceneParams().as_dict(), 0.0, 20, 1, 0, 600.0)
    assert tuple(d["methods"]) == simulation.METHODS
    assert not d["failed"].any()
    assert np.nanmax(np.abs(d["focal"][:, :THREE])) < 1e-6
    assert np.nanmax(d["translation"][:, :THREE]) < 1e-6 and np.nanmax(d["rotation"][:, :THREE]) < 1e-6


def test_moderate_noise_three_view_beats_the_fixating_pair():
    lv = simulation.run([0.5], 300, peers=False, progress=False).levels[0]
    assert lv.failures["3view"] == 0 and lv.failures["3view-paper"] == 0
    # Against every pair on all three errors, not only against the fixating one.
    for m in simulation.TWO_VIEW:
        assert lv.rms_f["3view"] < lv.rms_f[m] and lv.rms_t["3view"] < lv.rms_t[m] and lv.rms_r["3view"] < lv.rms_r[m], m
    # The fixating pair's f and f'' are far worse than three-view's; the other pairs' are not.
    f3 = lv.rms_f_camera["3view"]
    f02 = lv.rms_f_camera["2view02"]
    assert f02[0] > 3 * f3[0] and f02[2] > 3 * f3[2], (f02, f3)
    assert lv.rms_f["2view12"] < 0.5 * lv.rms_f["2view02"] and lv.rms_f["2view01"] < 0.5 * lv.rms_f["2view02"]
    # Per-camera and per-pair values are the pooled ones split up (three-view pools f, f', f''
    # and the pairs 01, 02 for E_t, as Eq. 29 uses t1 and t2).
    assert np.isclose(np.sqrt(np.mean(np.square(f3))), lv.rms_f["3view"], rtol=1e-12)
    t3 = lv.rms_t_pair["3view"]
    assert np.isclose(np.sqrt(np.mean(np.square(t3[:2]))), lv.rms_t["3view"], rtol=1e-12)
    assert np.isnan(lv.rms_f_camera["2view02"][1]) and np.isnan(lv.rms_t_pair["2view02"][0])


def test_a_level_runs_from_its_seed_alone():
    scene = simulation.SceneParams()
    a, _ = simulation.run_level(scene, 1.0, 15, 1_000_003, peers=False)
    b, _ = simulation.run_level(scene, 1.0, 15, 1_000_003, peers=False)
    res = simulation.run([0.5, 1.0], 15, scene=scene, seed=0, peers=False, progress=False)
    same = lambda x, y: np.array_equal(np.array(list(x.values())), np.array(list(y.values())), equal_nan=True)  # noqa: E731
    for lv in (b, res.levels[1]):
        assert same(lv.rms_f, a.rms_f) and same(lv.rms_t_pair, a.rms_t_pair) and lv.failures == a.failures
    assert not same(res.levels[0].rms_f, a.rms_f)


def test_outputs_are_written(tmp_path):
    res = simulation.run([0.0, 1.0], 20, peers=True, peer_trials=3, progress=False)
    files = simulation.write_outputs(res, tmp_path)
    names = {f.name for f in files}
    assert {"summary.md", "fig7_views.png", "fig8_focal.png", "fig9_translation.png", "fig10_rotation.png", "failures.csv",
            "fig8_focal_per_camera.png", "focal_length_rms_px_per_camera.csv", "translation_rms_deg_per_pair.csv"} <= names
    text = (tmp_path / "summary.md").read_text()
    assert "Failures" in text and "3view-paper" in text and "The paper's claims" in text and "commit" in text
    rows = (tmp_path / "focal_length_rms_px.csv").read_text().splitlines()
    assert rows[0].startswith("sigma,trials,3view,3view-paper") and "poselib-shared01" in rows[0] and len(rows) == 3
    per_camera = (tmp_path / "focal_length_rms_px_per_camera.csv").read_text().splitlines()
    assert "2view02 f''" in per_camera[0] and len(per_camera) == 3


def test_ctrl_c_interrupts_the_trials_inside_one_core_call():
    """SIGINT arrives 0.5 s into a core call of ~100 s on 2 cores: the binding checks for it
    between its short runs of trials."""
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
    start = time.monotonic()
    # Python's own handler, even if this process was started with SIGINT ignored (a background job).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            _core.paper_trials(simulation.SceneParams().as_dict(), 1.0, 200_000, 0, 0, 600.0)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    assert time.monotonic() - start < 5


def test_ctrl_c_stops_a_running_simulate_promptly_and_leaves_no_output(tmp_path):
    out = tmp_path / "simulation"
    proc = subprocess.Popen([sys.executable, "-m", "threeview.cli", "simulate", "-o", str(out), "--trials", "1000000", "--sigmas", "1",
                             "--no-peers"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=with_default_sigint)
    try:
        assert "simulate on serial" in proc.stderr.readline()  # printed just before the trials start
        time.sleep(1.0)
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        waited = time.monotonic() - sent
    finally:
        proc.kill()
    assert proc.returncode == 130 and "interrupted; nothing was written" in err, err
    assert "Traceback" not in err
    assert waited < 5, waited
    assert list(tmp_path.iterdir()) == []  # neither the folder nor its temporary sibling



def test_an_interrupted_simulate_closes_its_progress_bar(monkeypatch):
    from tqdm import tqdm

    real, levels = simulation.run_level, []

    def one_level_then_ctrl_c(*args, **kwargs):
        if levels:
            raise KeyboardInterrupt
        levels.append(real(*args, **kwargs))
        return levels[-1]

    monkeypatch.setattr(simulation, "run_level", one_level_then_ctrl_c)
    # The traceback keeps the run's frames, and so its bar, alive (as in an interactive session).
    with pytest.raises(KeyboardInterrupt) as interrupted:
        simulation.run([0.5, 1.0, 2.0], 20, peers=False, progress=True)
    assert len(levels) == 1
    assert interrupted.traceback and not list(tqdm._instances), "a progress bar was left open"
