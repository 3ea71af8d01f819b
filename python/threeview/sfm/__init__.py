"""Many images: ``threeview sfm`` (a photo set or a video self-calibrated from its triplets,
then mapped by pycolmap) and ``threeview calibrate`` (the same self-calibration written into a
COLMAP database). Stages: ``inputs`` -> ``viewgraph`` -> ``triplets`` -> ``calibration`` ->
``colmap`` -> ``outputs``; ``run`` drives them."""

from .calibration import CameraCalibration, self_calibrate
from .inputs import ImageSet, read_inputs
from .options import CalibrateOptions, SfmOptions
from .run import SfmResult, calibrate, sfm

__all__ = ["CalibrateOptions", "CameraCalibration", "ImageSet", "SfmOptions", "SfmResult", "calibrate", "read_inputs", "self_calibrate", "sfm"]
