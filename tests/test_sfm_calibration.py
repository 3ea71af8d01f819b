"""N-view self-calibration's rules (``threeview.sfm.calibration``: the robust combination of
the triplets' estimates, "not determined", the priors' order) and the images' EXIF focal
lengths (``threeview.sfm.inputs.exif_focal_length``), and ``calibrate`` writing a lens's radial
term beside its focal prior into a COLMAP database."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
pycolmap = pytest.importorskip("pycolmap")

from threeview.render import procedural_texture  # noqa: E402
from threeview.sfm import calibrate, read_inputs, self_calibrate  # noqa: E402
from threeview.sfm.calibration import DEFAULT_FOCAL_FACTOR  # noqa: E402
from threeview.sfm.triplets import TripletEstimate  # noqa: E402

from helpers import colmap_database  # noqa: E402


def _estimate(views, f, std, reliable=True):
    return TripletEstimate(views, 100, focal_lengths=tuple(f), focal_std=tuple(std), reliable=reliable)


def test_self_calibration_is_robust_to_one_wrong_triplet():
    est = [_estimate((0, 1, 2), (1000 * (1 + d), 900, 800), (0.005, 0.01, 0.01)) for d in (-0.004, 0.0, 0.003, 0.005)]
    est.append(_estimate((0, 1, 2), (1300, 900, 800), (0.005, 0.01, 0.01)))
    cal = self_calibrate(est, [(1000, 800)] * 3)[0]
    assert cal.determined and abs(cal.focal_length / 1000 - 1) < 0.005
    assert sum(e.used for e in cal.estimates) == 4
    assert 0.001 < cal.rel_std < 0.01


def test_self_calibration_says_not_determined_and_uses_the_prior():
    est = [_estimate((0, 1, 2), (700, 9000, 900), (0.4, 0.5, float("nan")), reliable=False)]
    cals = self_calibrate(est, [(1000, 800)] * 3, focal_prior=850.0)
    assert not any(c.determined for c in cals)
    assert all(c.prior == 850.0 and c.prior_source == "user prior" for c in cals)
    assert "not determined by these images" in cals[0].statement
    start, implausible, nan = self_calibrate(est, [(1000, 800)] * 3)
    assert start.prior == pytest.approx(700) and "start" in start.prior_source
    assert implausible.prior == pytest.approx(DEFAULT_FOCAL_FACTOR * 1000)
    assert not nan.determined and np.isfinite(nan.rel_std)


def test_agreeing_estimates_of_nearly_collinear_unreliable_triplets_do_not_determine_a_focal_length():
    """castle-P19's 0015: four unreliable triplets of nearly collinear centres agreed on a focal
    length 3.7 % off the truth at +-0.9 %; such agreement is no evidence, one other estimate is."""
    def est(f, angle, reliable=False):
        e = _estimate((0, 1, 2), (f, 900, 800), (0.002, 0.01, 0.01), reliable=reliable)
        e.min_centre_angle_deg = angle
        return e

    collinear = [est(1000 * (1 + d), 0.4) for d in (-0.003, 0.0, 0.002, 0.004)]
    cal = self_calibrate(collinear, [(1000, 800)] * 3)[0]
    assert not cal.determined and "nearly collinear" in cal.statement
    assert cal.prior == pytest.approx(cal.focal_length)  # still the mapper's start
    assert self_calibrate(collinear + [est(1001, 20.0)], [(1000, 800)] * 3)[0].determined
    assert self_calibrate(collinear + [est(1001, 0.4, reliable=True)], [(1000, 800)] * 3)[0].determined
    # Angles at or above the initialiser's warning are not collinear; a missing angle is not either.
    assert self_calibrate([est(1000, 10.0), est(1002, None)], [(1000, 800)] * 3)[0].determined


def _exif_jpeg(path, size, focal_35mm=None, seed=5):
    """A JPEG of ``size`` textured by ``seed`` carrying a 35 mm-equivalent focal length in its EXIF."""
    from PIL import Image

    w, h = size
    img = Image.fromarray(cv2.cvtColor(cv2.resize(procedural_texture(np.random.default_rng(seed), size=(256, 256)), (w, h)),
                                       cv2.COLOR_BGR2RGB))
    exif = Image.Exif()
    if focal_35mm is not None:
        exif.get_ifd(0x8769)[0xA405] = focal_35mm
    img.save(path, exif=exif)


def test_exif_focal_length_is_read_as_colmap_reads_it(tmp_path):
    from threeview.sfm.inputs import exif_focal_length

    # Five different images: a photo set holding one image twice is refused.
    for k in range(3):
        _exif_jpeg(tmp_path / f"{k}.jpg", (640, 480), focal_35mm=28, seed=5 + k)
    cv2.imwrite(str(tmp_path / "3.png"), cv2.flip(cv2.imread(str(tmp_path / "0.jpg")), 1))
    _exif_jpeg(tmp_path / "4.jpg", (640, 480), seed=9)
    # COLMAP: the 35 mm-equivalent focal length over the 36 x 24 mm film's diagonal, 43.27 mm.
    expected = 28 * np.hypot(640, 480) / 43.27
    assert exif_focal_length(tmp_path / "0.jpg") == pytest.approx(expected, rel=1e-9)
    assert exif_focal_length(tmp_path / "3.png") is None and exif_focal_length(tmp_path / "4.jpg") is None
    # The same as pycolmap's reading, which decodes the file; and without the 35 mm tag, the focal
    # length in mm over the sensor width of COLMAP's camera database (a 36 mm wide sensor).
    assert exif_focal_length(tmp_path / "0.jpg") == pytest.approx(pycolmap.Bitmap.read(str(tmp_path / "0.jpg"), False).exif_focal_length())
    from PIL import Image
    from PIL.TiffImagePlugin import IFDRational

    exif = Image.Exif()
    exif[0x010F], exif[0x0110] = "Canon", "Canon EOS 5D Mark II"
    exif.get_ifd(0x8769)[0x920A] = IFDRational(50, 1)
    Image.open(tmp_path / "4.jpg").save(tmp_path / "mm.jpg", exif=exif)
    assert exif_focal_length(tmp_path / "mm.jpg") == pytest.approx(50 / 36 * 640)
    (tmp_path / "mm.jpg").unlink()
    images = read_inputs(tmp_path)
    assert images.exif_focal[:3] == [pytest.approx(expected)] * 3 and images.exif_focal[3:] == [None, None]
    assert read_inputs(tmp_path, exif=False).exif_focal == [None] * 5


def test_self_calibration_uses_the_images_prior_only_where_they_do_not_determine_it():
    good = [_estimate((0, 1, 2), (1000 * (1 + d), 9000, 800), (0.005, 0.5, 0.5), reliable=d != 0) for d in (-0.002, 0.0, 0.002)]
    determined, undetermined, without = self_calibrate(good, [(1000, 800)] * 3, image_priors=[1100.0, 950.0, None])
    assert determined.determined and determined.prior == pytest.approx(1000, rel=0.01)
    assert "EXIF focal length is 1100.0 px (+10.0 %)" in determined.statement
    assert not undetermined.determined and undetermined.prior == 950.0 and undetermined.prior_source == "EXIF focal length"
    assert "using the EXIF focal length, 950.0 px" in undetermined.statement
    assert without.image_prior is None and without.prior_source != "EXIF focal length"
    # The user's prior comes first; one camera of several images takes the median of theirs.
    assert self_calibrate(good, [(1000, 800)] * 3, focal_prior=870.0, image_priors=[None, 950.0, None])[1].prior == 870.0
    shared = self_calibrate(good, [(1000, 800)] * 3, groups=[[1, 2]], image_priors=[None, 950.0, 990.0])[0]
    assert shared.image_prior == pytest.approx(970.0)


def test_the_statement_is_composed_from_the_fields():
    """Known focal length, the mapper's hold: fields the statement says in words, never edits."""
    from dataclasses import replace

    from threeview.sfm.calibration import CameraCalibration, Estimate, MapperHold

    weak = Estimate((0, 1, 2), 900.0, 0.4, False, used=True)
    cal = CameraCalibration([0], 900.0, 0.4, False, prior=1200.0, prior_source="default guess 1.2 x image size", estimates=[weak])
    why = "focal length not determined by these images (its 1 triplet estimates give f = 900.0 px only to +- 40 %)"
    assert cal.statement == why + "; using the default guess 1.2 x image size, 1200.0 px"
    cal.held_by_mapper = MapperHold(3, 5, 5)
    assert cal.statement == why + ("; using the default guess 1.2 x image size, 1200.0 px; "
                                   "held by the mapper (refined, it registered only 3 of 5 images)")
    assert cal.prior_statement == ("default guess 1.2 x image size; held by the mapper (with it refined, bundle adjustment "
                                   "registered 3 of 5 images, held 5)")
    known = replace(cal, held_by_mapper=None, known_focal=800.0, prior=800.0, prior_source="known (given), held")
    assert known.statement == why + "; the given focal length 800.0 px is used and held"
    strong = Estimate((0, 1, 2), 900.0, 0.01, True, used=True)
    determined = CameraCalibration([0], 900.0, 0.01, True, estimates=[strong, strong], image_prior=990.0,
                                   image_prior_source="EXIF focal length", known_focal=900.0)
    assert determined.statement == ("f = 900.0 px +- 1 % from 2 triplet estimates; the EXIF focal length is 990.0 px (+10.0 %); "
                                    "the given focal length 900.0 px is used and held")


def test_calibrate_writes_the_lens_radial_term_beside_the_focal_prior(tmp_path):
    """A database of one SIMPLE_RADIAL camera for a walk seen through a known lens (k1 = -0.08):
    the lens is estimated and removed before the triplets, and k1 for the written focal length
    is written beside it, the model kept; the same database with a pinhole camera is biased."""
    from threeview.sfm.synthetic import walk
    from threeview.warp import SimpleRadial, warp

    images, cameras = walk(8, (640, 480), seed=2)
    K = cameras[0].K
    names = [f"frame{k}.png" for k in range(len(images))]
    warped = [warp(img, K, SimpleRadial(K[0, 0], (K[0, 2], K[1, 2]), -0.08))[0] for img in images]
    db = colmap_database(tmp_path, names, warped, "SIMPLE_RADIAL", pycolmap.CameraMode.SINGLE)
    shutil.copy(db, tmp_path / "pinhole.db")
    cals, _, _, camera_ids, lenses = calibrate(db, verbose=False)
    (cal,), (lens,) = cals, lenses
    assert lens.applied and lens.doubt is None, lens.statement
    database = pycolmap.Database.open(str(db))
    try:
        written = database.read_camera(camera_ids[0])
    finally:
        database.close()
    assert written.model.name == "SIMPLE_RADIAL" and written.has_prior_focal_length
    assert written.params[0] == pytest.approx(cal.prior)
    assert written.params[3] == pytest.approx(lens.estimate.colmap_k1(cal.prior)) and abs(written.params[3] + 0.08) < 0.02, written.params
    assert abs(cal.focal_length / K[0, 0] - 1) < 0.03, (cal.focal_length, K[0, 0])
    # The same matches under a pinhole camera: nothing removed, nothing determined, k1 nowhere to go.
    database = pycolmap.Database.open(str(tmp_path / "pinhole.db"))
    try:
        camera = database.read_camera(camera_ids[0])
        database.update_camera(pycolmap.Camera(model="SIMPLE_PINHOLE", width=camera.width, height=camera.height,
                                               params=camera.params[:3], camera_id=camera.camera_id))
    finally:
        database.close()
    (biased,), *_, (pinhole,) = calibrate(tmp_path / "pinhole.db", verbose=False)
    assert not pinhole.applied and "biased" in pinhole.doubt
    assert not biased.determined and "biased" in biased.statement
