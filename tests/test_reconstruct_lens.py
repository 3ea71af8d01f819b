"""`reconstruct` (and `batch`'s options) with a camera model: the rendered room corner seen
through a known lens (threeview.warp, COLMAP's SIMPLE_RADIAL at k1 = -0.08, one lens for the
three views), reconstructed with a radial model (the lens removed before the initialiser, k1
refined by bundle adjustment) and with a pinhole one (reported biased); the outputs carry the
model and its params; a bad model is refused before any work."""

import json

import cv2
import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from threeview import cli, pipeline, report  # noqa: E402
from threeview.errors import InvalidInputError  # noqa: E402
from threeview.options import ReconstructOptions  # noqa: E402
from threeview.render import corner_scene  # noqa: E402
from threeview.warp import SimpleRadial, warp  # noqa: E402

FOCAL, K1 = 1000.0, -0.08


@pytest.fixture(scope="module")
def warped(tmp_path_factory):
    """The three views through the lens as PNG files, and the mask of what the lens sees of the
    rendered images (one for all three: one lens, one K)."""
    folder = tmp_path_factory.mktemp("warped")
    scene = corner_scene(focal_lengths=(FOCAL,) * 3)
    paths = []
    for k, (camera, image) in enumerate(zip(scene.cameras, scene.images)):
        K = camera.K
        out, mask = warp(image, K, SimpleRadial(K[0, 0], (K[0, 2], K[1, 2]), K1))
        paths.append(folder / f"view{k}.png")
        cv2.imwrite(str(paths[-1]), out)
    cv2.imwrite(str(folder / "mask.png"), 255 * mask)
    return paths, folder / "mask.png"


@pytest.fixture(scope="module")
def radial(warped, tmp_path_factory):
    """`threeview reconstruct --camera-model SIMPLE_RADIAL`: its output folder."""
    paths, mask = warped
    out = tmp_path_factory.mktemp("radial") / "out"
    assert cli.main(["reconstruct", *map(str, paths), "-o", str(out), "--mask", str(mask), "--camera-model", "SIMPLE_RADIAL",
                     "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def pinhole(warped):
    paths, mask = warped
    return pipeline.refine(pipeline.reconstruct(paths, masks=mask, camera_model="SIMPLE_PINHOLE"))


def focal_errors(focal_lengths) -> np.ndarray:
    return np.abs(np.asarray(focal_lengths) / FOCAL - 1)


def test_a_radial_model_removes_the_lens_and_recovers_the_focal_lengths_and_k1(radial, pinhole):
    rec = json.loads((radial / "reconstruction.json").read_text())
    assert rec["camera_model"] == "SIMPLE_RADIAL"
    assert rec["lens"]["removed_before_triplets"] and rec["lens"]["doubt"] is None, rec["lens"]
    assert rec["diagnostics"]["initial_reliable"], rec["diagnostics"]["warnings"]
    refined = rec["refined"]["cameras"]
    radial_errors = focal_errors([c["focal_length"] for c in refined])
    pinhole_errors = focal_errors(pinhole.refinement.focal_lengths)
    # The pinhole fit absorbs the lens into the focal lengths (~12 % here); the radial one does not.
    assert radial_errors.max() < 0.01 and pinhole_errors.min() > 0.05, (radial_errors, pinhole_errors)
    # COLMAP's SIMPLE_RADIAL: f, cx, cy, k; k refined from the lens's start to near the truth.
    assert all(c["camera_model"] == "SIMPLE_RADIAL" and len(c["params"]) == 4 for c in refined)
    k1 = np.array([c["params"][3] for c in refined])
    assert np.abs(k1 - K1).max() < 0.01, k1
    start = np.array([c["params"][3] for c in rec["initial"]["cameras"]])
    assert np.all(start < -0.02) and np.any(np.abs(k1 - start) > 1e-4), (start, k1)


def test_a_pinhole_model_on_the_distorting_lens_reports_biased_focal_lengths(pinhole):
    assert pinhole.lens.estimate.visible and not pinhole.lens.applied
    assert not pinhole.initial_reliable and not report.reliable(pinhole)
    biased = [r for r in pinhole.unreliable_reasons if "biased" in r and "SIMPLE_PINHOLE" in r]
    assert biased, pinhole.unreliable_reasons
    summary = report.summary(pinhole)
    assert summary["camera_model"] == "SIMPLE_PINHOLE" and biased[0] in summary["unreliable_because"]
    assert all(len(p) == 3 for p in summary["camera_params"])  # f, cx, cy: no distortion term


def test_the_outputs_carry_the_camera_model_and_its_params(radial):
    rec = json.loads((radial / "reconstruction.json").read_text())
    for name, cameras in (("refined", rec["refined"]["cameras"]), ("initial", rec["initial"]["cameras"])):
        model = pycolmap.Reconstruction(str(radial / "colmap" / name))
        for k, camera in enumerate(cameras):
            colmap = model.cameras[model.images[k + 1].camera_id]
            assert colmap.model.name == "SIMPLE_RADIAL"
            np.testing.assert_allclose(colmap.params, camera["params"], rtol=1e-12)
    html = (radial / "reconstruction.html").read_text()
    assert "SIMPLE_RADIAL" in html and f"{rec['refined']['cameras'][0]['params'][3]:.4g}" in html


def test_a_bad_camera_model_is_refused_by_name_before_any_work(tmp_path):
    with pytest.raises(InvalidInputError, match="invalid camera_model") as exc:
        ReconstructOptions(camera_model="simple_radial")
    assert exc.value.argument == "camera_model"
    # Checked with the options, before the (missing) images are read.
    with pytest.raises(InvalidInputError) as exc:
        pipeline.reconstruct([tmp_path / "missing.png"] * 3, camera_model="FISHEYE")
    assert exc.value.argument == "camera_model"
    with pytest.raises(SystemExit):  # the CLI's choices
        cli.main(["batch", str(tmp_path / "jobs.csv"), "-o", str(tmp_path / "out"), "--camera-model", "FISHEYE"])


def test_batch_gives_every_job_the_camera_model(warped, tmp_path):
    paths, _ = warped
    jobs = tmp_path / "jobs.csv"
    jobs.write_text("job,image0,image1,image2\nlens," + ",".join(map(str, paths)) + "\n")
    assert cli.main(["batch", str(jobs), "-o", str(tmp_path / "out"), "--workers", "0", "--no-refine", "--camera-model", "SIMPLE_RADIAL"]) == 0
    rec = json.loads((tmp_path / "out" / "jobs" / "lens" / "reconstruction.json").read_text())
    assert rec["camera_model"] == "SIMPLE_RADIAL" and rec["lens"]["removed_before_triplets"]
    assert all(c["camera_model"] == "SIMPLE_RADIAL" and c["params"][3] < -0.02 for c in rec["initial"]["cameras"])


def test_images_of_different_sizes_have_no_one_lens_and_say_so():
    lens = pipeline.lens_of_three([], [(640, 480), (640, 480), (480, 640)], np.zeros((3, 2)), ReconstructOptions())
    assert lens.estimate is None and not lens.applied and lens.doubt is None
    assert "differ in size" in lens.statement
