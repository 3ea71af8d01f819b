"""``threeview sfm``'s output folder: built beside OUT and renamed into place (outputs.OutputFolder),
so a user's folder is never mixed with outputs, a finished one is replaced only with
--overwrite, a failed run leaves nothing, and nothing written names the staging folder."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

cv2 = pytest.importorskip("cv2")
pycolmap = pytest.importorskip("pycolmap")

from threeview.errors import InvalidInputError  # noqa: E402
from threeview.export import staging_prefix  # noqa: E402
from threeview.sfm import SfmOptions, sfm  # noqa: E402
from threeview.sfm import run as sfm_run  # noqa: E402
from threeview.sfm.synthetic import zoom_set  # noqa: E402

OPTIONS = SfmOptions(n_features=1500, max_size=None, per_image=3, verbose=False, mapper_threads=1)


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    folder = tmp_path_factory.mktemp("photos")
    for k, image in enumerate(zoom_set(5, (320, 240), seed=1)[0]):
        cv2.imwrite(str(folder / f"view{k}.png"), image)
    return folder


@pytest.fixture(scope="module")
def finished(photos, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "out"
    return sfm(photos, out, replace(OPTIONS, undistort=True)), out


def nothing_beside(out) -> bool:
    """No staging folder and no lock file of ``out`` left in its parent."""
    return not [p for p in out.parent.iterdir() if p.name.startswith(staging_prefix(out)) or p.name == f".{out.name}.lock"]


def test_a_users_file_in_out_is_refused_naming_the_flag_and_left_alone(photos, tmp_path, capsys):
    from threeview.cli import main

    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["sfm", str(photos), "-o", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["notes.txt"] and nothing_beside(out)


def test_the_finished_folder_holds_the_outputs_and_names_no_staging_folder(finished):
    result, out = finished
    assert (out / "manifest.json").is_file() and result.model is not None and nothing_beside(out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"] == "sfm" and {e["path"] for e in manifest["files"]} >= {"report.json", "database.db", "colmap/cameras.bin"}
    assert all(Path(f).is_file() and out in Path(f).parents for f in result.report["files"])
    prefix = staging_prefix(out).encode()
    for path in out.rglob("*"):  # report.json, the database, the models, the HTML
        assert not path.is_file() or prefix not in path.read_bytes(), path
    assert result.graph.features.path == out / "database.db" and len(result.graph.features[0].keypoints) > 0
    assert pycolmap.Reconstruction(str(out / "colmap")).num_reg_images() == result.model.num_reg_images()


def test_the_outputs_for_the_next_tools_are_listed_verified_and_lead_to_the_images(finished, photos):
    """transforms.json beside colmap/ with every registered image, its paths leading from OUT to
    the photos; dense/ (asked for) read back as a pinhole model of the same images and points;
    every file of either in the report's files and the manifest."""
    result, out = finished
    registered = sorted(im.name for im in result.model.images.values() if im.has_pose)
    meta = json.loads((out / "transforms.json").read_text())
    assert sorted((out / f["file_path"]).resolve() for f in meta["frames"]) == [(photos / n).resolve() for n in registered]
    dense = pycolmap.Reconstruction(str(out / "dense" / "sparse"))
    # SIMPLE_PINHOLE (sfm's) stays what it is: COLMAP copies the images of a camera without distortion.
    assert {c.model.name for c in dense.cameras.values()} <= {"PINHOLE", "SIMPLE_PINHOLE"}
    assert dense.num_points3D() == result.model.num_points3D()
    assert sorted(p.name for p in (out / "dense" / "images").iterdir()) == registered
    manifest = {e["path"] for e in json.loads((out / "manifest.json").read_text())["files"]}
    written = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file() and p.parts[len(out.parts)] == "dense"}
    written |= {"transforms.json", "sparse_pc.ply"}
    assert written <= manifest and written <= {Path(f).relative_to(out).as_posix() for f in result.report["files"]}
    assert "undistorted images (pycolmap)" in result.stage_seconds


def test_a_finished_folder_is_replaced_only_with_overwrite(finished, photos):
    _, out = finished
    before = (out / "report.json").stat().st_mtime_ns
    with pytest.raises(InvalidInputError, match="--overwrite"):
        sfm(photos, out, OPTIONS)
    assert (out / "report.json").stat().st_mtime_ns == before and nothing_beside(out)
    (out / "added.txt").write_text("not an output")
    sfm(photos, out, OPTIONS, overwrite=True)
    assert not (out / "added.txt").exists() and (out / "report.json").stat().st_mtime_ns != before and nothing_beside(out)
    assert (out / "transforms.json").is_file() and not (out / "dense").exists()  # undistorted images only when asked


def test_a_failed_run_leaves_no_folder(photos, tmp_path, monkeypatch):
    def fail(*args, **kwargs):
        raise RuntimeError("stopped after the view graph")

    monkeypatch.setattr(sfm_run, "select_triplets", fail)
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="after the view graph"):
        sfm(photos, out, OPTIONS)
    assert not out.exists() and nothing_beside(out)


def test_overwrite_refuses_a_folder_holding_the_input(photos, tmp_path):
    inside = tmp_path / "images"
    shutil.copytree(photos, inside)
    with pytest.raises(InvalidInputError, match="holds the input"):
        sfm(inside, tmp_path, OPTIONS, overwrite=True)
    assert len(list(inside.glob("*.png"))) == 5
