"""The paper's simulation end to end on a few trials (no figure tuned to pass)."""

import numpy as np

from threeview import _core, simulation


def test_noise_free_three_view_is_exact():
    d = _core.paper_trials(simulation.SceneParams().as_dict(), 0.0, 20, 1, 0, 600.0)
    assert not d["failed"].any()
    assert np.nanmax(np.abs(d["focal"][:, :3])) < 1e-6
    assert np.nanmax(d["translation"][:, :3]) < 1e-6 and np.nanmax(d["rotation"][:, :3]) < 1e-6


def test_moderate_noise_three_view_beats_the_fixating_pair():
    res = simulation.run([0.5], 300, peers=False, progress=False)
    lv = res.levels[0]
    assert lv.failures["3view"] <= lv.failures["2view02"]
    assert lv.rms_t["3view"] < lv.rms_t["2view02"] and lv.rms_r["3view"] < lv.rms_r["2view02"]
    assert lv.rms_f["3view"] < lv.rms_f["2view02"]


def test_outputs_are_written(tmp_path):
    res = simulation.run([0.0, 1.0], 20, peers=True, peer_trials=3, progress=False)
    files = simulation.write_outputs(res, tmp_path)
    names = {f.name for f in files}
    assert {"summary.md", "fig7_views.png", "fig8_focal.png", "fig9_translation.png", "fig10_rotation.png", "failures.csv"} <= names
    text = (tmp_path / "summary.md").read_text()
    assert "Failures" in text and "3view" in text
    rows = (tmp_path / "focal_length_rms_px.csv").read_text().splitlines()
    assert rows[0].startswith("sigma,trials,3view") and "poselib-shared01" in rows[0] and len(rows) == 3
