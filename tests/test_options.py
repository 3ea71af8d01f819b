"""One options object per command, checked once when it is made (``threeview.options``,
``threeview.sfm.options``): no consumer checks it again, keywords still build it, and the CLI's
errors name its own flags, before any work."""

from __future__ import annotations

import numpy as np
import pytest

from threeview import batch, cli, pipeline
from threeview.errors import InvalidInputError
from threeview.options import ReconstructOptions
from threeview.sfm.options import CalibrateOptions, SfmOptions

GREY = np.random.default_rng(0).integers(0, 255, (96, 128), dtype=np.uint8)


class Stop(Exception):
    """Raised where the work would start: the checks before it have run."""


def stop(*args, **kwargs):
    raise Stop


def write_images(folder) -> list[str]:
    import cv2

    paths = [str(folder / f"{k}.png") for k in range(3)]
    for path in paths:
        cv2.imwrite(path, GREY)
    return paths


def test_reconstruct_options_are_checked_once_when_made(monkeypatch, tmp_path):
    calls = []
    real = ReconstructOptions.validate
    monkeypatch.setattr(ReconstructOptions, "validate", lambda self: calls.append(self) or real(self))
    monkeypatch.setattr(pipeline, "detect_images", stop)
    options = ReconstructOptions(threshold=2.0)
    with pytest.raises(Stop):
        pipeline.reconstruct([GREY] * 3, options)
    assert len(calls) == 1  # made once, used as it is
    with pytest.raises(Stop):
        pipeline.reconstruct([GREY] * 3, max_size=None)  # the README's keyword use
    assert len(calls) == 2 and calls[-1].max_size is None
    paths = write_images(tmp_path)
    with pytest.raises(Stop):
        cli.main(["reconstruct", *paths, "-o", str(tmp_path / "out"), "--quiet"])
    assert len(calls) == 3 and not (tmp_path / "out").exists()


def test_keywords_replace_the_fields_of_given_options_and_unknown_ones_are_refused(monkeypatch):
    seen = []
    monkeypatch.setattr(pipeline, "detect_images", lambda *a, **k: seen.append(k) or stop())
    with pytest.raises(Stop):
        pipeline.reconstruct([GREY] * 3, ReconstructOptions(n_features=500, clahe=True), n_features=900)
    assert seen[0]["n_features"] == 900 and seen[0]["clahe"] is True
    with pytest.raises(TypeError, match="unexpected keyword argument 'n_feature'"):
        pipeline.reconstruct([GREY] * 3, n_feature=900)
    with pytest.raises(InvalidInputError, match="invalid options: expected a ReconstructOptions"):
        pipeline.reconstruct([GREY] * 3, {"n_features": 900})


def test_the_checks_that_need_the_images_name_the_option():
    options = ReconstructOptions(principal_point=(500.0, 10.0), focal_prior=700.0)
    with pytest.raises(InvalidInputError, match="principal_point: \\(500.0, 10.0\\) lies outside") as e:
        options.check_images([(128, 96)] * 3)
    assert e.value.argument == "principal_point"
    with pytest.raises(InvalidInputError, match="same_camera: the images differ"):
        ReconstructOptions(same_camera=True).check_images([(128, 96), (128, 96), (96, 128)])


@pytest.mark.parametrize("make, argument", [
    (lambda: ReconstructOptions(mode="fast"), "mode"),
    (lambda: ReconstructOptions(focal_prior=700.0, known_focal=700.0), "focal_prior"),
    (lambda: SfmOptions(window=1), "window"),
    (lambda: SfmOptions(mapper="glomap"), "mapper"),
    (lambda: SfmOptions(pairs="vocab-tree"), "pairs"),
    (lambda: CalibrateOptions(per_image=0), "per_image"),
    (lambda: CalibrateOptions(focal_prior=float("nan")), "focal_prior"),
    (lambda: CalibrateOptions(threshold=-1.0), "threshold"),
])
def test_a_bad_option_is_refused_when_the_object_is_made(make, argument):
    with pytest.raises(InvalidInputError) as e:
        make()
    assert e.value.argument == argument


def test_batch_settings_are_reconstructs_options_with_each_jobs_own(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(pipeline, "reconstruct", lambda images, options, **k: seen.append(options) or stop())
    job = batch.Job("a", tuple(write_images(tmp_path)), principal_point=(60.0, 40.0), known_focal=(300.0,))
    row = batch.run_job(job, batch.Settings(ReconstructOptions(n_features=900, same_camera=True)), str(tmp_path / "out"))
    assert row["status"] == "failed" and row["error"] == "Stop"
    assert seen[0] == ReconstructOptions(n_features=900, same_camera=True, principal_point=(60.0, 40.0), known_focal=(300.0,))


@pytest.mark.parametrize("argv, flag", [
    (["batch", "{manifest}", "-o", "{out}", "--threshold", "-1"], "--threshold"),
    (["batch", "{manifest}", "-o", "{out}", "--features", "4"], "--features"),
    (["sfm", "{folder}", "-o", "{out}", "--triplets-per-image", "-2"], "--triplets-per-image"),
    (["sfm", "{folder}", "-o", "{out}", "--features", "4"], "--features"),
    (["calibrate", "{folder}/database.db", "--focal-prior", "-5"], "--focal-prior"),
])
def test_the_cli_names_its_flag_before_any_work(argv, flag, tmp_path, capsys):
    manifest = tmp_path / "jobs.csv"
    manifest.write_text("image0,image1,image2\na.png,b.png,c.png\n")
    argv = [a.format(manifest=manifest, out=tmp_path / "out", folder=tmp_path) for a in argv]
    assert cli.main(argv) == 2
    assert f"invalid {flag}" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_cli_names_its_flag_for_the_checks_that_need_the_images(tmp_path, capsys):
    paths = write_images(tmp_path)
    assert cli.main(["reconstruct", *paths, "-o", str(tmp_path / "out"), "--principal-point", "500", "10"]) == 2
    assert "invalid --principal-point: (500.0, 10.0) lies outside the images" in capsys.readouterr().err
    assert cli.main(["reconstruct", *paths, "-o", str(tmp_path / "out"), "--known-focal", "1e6"]) == 2
    assert "invalid --known-focal: [1000000.0] px is outside" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_an_sfm_mask_from_the_api_is_read_and_checked_as_the_clis(tmp_path):
    import cv2

    grey = np.zeros((40, 50), np.uint8)
    grey[10:30, 5:45] = 200
    from_array = SfmOptions(mask=grey).mask
    assert from_array.dtype == np.uint8 and set(np.unique(from_array)) == {0, 1}
    assert (from_array == (grey > 0)).all()
    cv2.imwrite(str(tmp_path / "mask.png"), grey)
    assert (SfmOptions(mask=str(tmp_path / "mask.png")).mask == from_array).all()
    with pytest.raises(InvalidInputError, match="no pixel is marked usable") as empty:
        SfmOptions(mask=np.zeros((40, 50)))
    assert empty.value.argument == "mask"
    with pytest.raises(InvalidInputError, match=r"expected an \(H, W\) numeric array"):
        SfmOptions(mask=np.ones((40, 50, 3)))
