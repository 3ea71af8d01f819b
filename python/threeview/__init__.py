"""threeview: initialise 3-D reconstruction from three uncalibrated views.

Implements Kanazawa, Sugaya & Kanatani, "Decomposing Three Fundamental Matrices for
Initializing 3-D Reconstruction from Three Views", IPSJ TCVA 6 (2014).

    >>> import threeview
    >>> res = threeview.decompose(F01, F02, F12, (p0, p1), (q0, q2), (r1, r2), image_size=(w, h))
    >>> res.cameras[1].R, res.cameras[1].t, res.focal_lengths
"""

from ._core import __version__
from .cameras import (
    Camera,
    FocalDiagnostics,
    MotionDiagnostics,
    ThreeViewResult,
    TwoViewResult,
    decompose,
    two_view,
    two_view_focal_lengths,
)
from .fundamental import FundamentalResult, find_fundamental, fundamental_8point, fundamental_optimal
from .points import THREE_VIEW, EpipolarFit, PointCloud, reconstruct_points, refine_on_matches, sample_colors, triangulate
from .errors import (
    ConvergenceError,
    DegenerateConfigurationError,
    ImaginaryFocalLengthError,
    InternalError,
    InvalidInputError,
    OutputError,
    ThreeViewError,
    TooFewMatchesError,
)

__all__ = [
    "__version__",
    "Camera",
    "FocalDiagnostics",
    "MotionDiagnostics",
    "ThreeViewResult",
    "TwoViewResult",
    "decompose",
    "fundamental_8point",
    "fundamental_optimal",
    "find_fundamental",
    "FundamentalResult",
    "two_view",
    "two_view_focal_lengths",
    "PointCloud",
    "THREE_VIEW",
    "reconstruct_points",
    "refine_on_matches",
    "EpipolarFit",
    "sample_colors",
    "triangulate",
    "ThreeViewError",
    "InvalidInputError",
    "TooFewMatchesError",
    "ImaginaryFocalLengthError",
    "DegenerateConfigurationError",
    "ConvergenceError",
    "InternalError",
    "OutputError",
]

# The pipeline's modules as attributes (``threeview.pipeline.reconstruct(...)``), after the names
# above that they import.
from . import inputs, outputs, pipeline, refine, report  # noqa: E402
