"""N-view self-calibration: the triplets' focal lengths combined per camera (one per image, or
one for all images) by a robust weighted mean of their logarithms, with an uncertainty; a
camera whose uncertainty stays above ``DETERMINED_STD`` is "not determined by these images" and
gets the user's prior instead, else its images' own prior (their EXIF focal length, or a COLMAP
database's prior), else its estimate as a mere start for bundle adjustment when plausible
(``PLAUSIBLE_FOCAL``), else COLMAP's default guess; never a confident wrong number. A determined
camera's statement says how its images' prior compares."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..initialiser import OPTIONS
from .triplets import TripletEstimate

#: The largest relative standard deviation of a focal length called determined: the 2 % beyond
#: which a determined value is wrong, at two standard deviations, where the combination gives
#: no credit for the number of triplets (``combine``). Measured on random worlds
#: (docs/verdict_random.md): 0 of 421 determined cameras > 2 % wrong on seeds 1000-1149 (with
#: credit for the count and 5 % as before, 167 of 1,026); validated on seeds 5000 and up.
DETERMINED_STD = 0.01
#: Smallest relative standard deviation credited to one triplet's focal length: the
#: Gauss-Newton covariance knows only the pairwise matching noise, not the F's bias.
SIGMA_FLOOR = 0.002
#: Relative standard deviation assumed for a triplet whose covariance is not available.
SIGMA_UNKNOWN = 0.1
#: Largest relative standard deviation kept (an infinite or NaN one from a singular covariance
#: becomes this: a weight of ~0, not a NaN).
SIGMA_CAP = 10.0
#: The standard deviation of an estimate from a triplet the initialiser calls unreliable is
#: multiplied by this (its verdict often concerns another camera or a near-degenerate pair).
UNRELIABLE_INFLATION = 3.0
#: A triplet's estimate further than this many (combined) standard deviations from the robust
#: centre is an outlier.
OUTLIER_SIGMAS = 3.0
#: A determined focal length that bundle adjustment moves by more than this (and beyond its
#: ``OUTLIER_SIGMAS``) is taken back: the 2 % beyond which a determined value counts as wrong.
DISAGREEMENT = 0.02
#: COLMAP's focal length guess without EXIF: 1.2 x the larger image side.
DEFAULT_FOCAL_FACTOR = 1.2
#: An undetermined estimate within this range (x the larger image side) is still a better start
#: for the mapper than the default guess; it is handed over as a start, flagged undetermined.
PLAUSIBLE_FOCAL = (0.3, 5.0)


@dataclass
class Estimate:
    views: tuple[int, int, int]
    focal_length: float
    rel_std: float
    reliable: bool
    used: bool = False
    #: From an unreliable triplet whose camera centres are nearly collinear.
    collinear: bool = False


class MapperHold(NamedTuple):
    """The mapping redone with a camera's focal length held: what each registered."""

    registered_refined: int  # images registered with the focal length refined
    registrable: int  # images the view graph could register
    registered_held: int  # images registered with it held


class MappedDisagreement(NamedTuple):
    """Bundle adjustment moved a determined focal length beyond its uncertainty."""

    mapped: float  # pixels
    change: float  # relative to the self-calibrated value
    sigmas: float  # in its standard deviations


class FocalDrift(NamedTuple):
    """Bundle adjustment moved an undetermined focal length where nothing supports it."""

    mapped: float  # pixels
    image_side: int  # the larger image side, pixels
    sigmas: float  # its distance from the triplets' estimate, in their standard deviations


@dataclass
class CameraCalibration:
    images: list[int]  # the images sharing this camera
    #: The self-calibrated focal length (pixels), None when the triplets give none.
    focal_length: float | None
    rel_std: float | None  # relative standard deviation of focal_length
    determined: bool
    #: The focal length handed to the mapper as a prior: focal_length when determined, else
    #: the user's prior or the default guess.
    prior: float = 0.0
    prior_source: str = ""
    estimates: list[Estimate] = field(default_factory=list)
    #: How the mapper's principal point was set (given, the image centre, or estimated).
    principal_point_source: str = ""
    #: What the mapped focal length rests on (given, self-calibrated, or not determined).
    mapped_focal_source: str = ""
    #: The focal length its images carry (pixels; the median over them), e.g. from EXIF, or None.
    image_prior: float | None = None
    image_prior_source: str = ""
    #: The user's calibrated focal length (pixels), used and held instead of the estimate.
    known_focal: float | None = None
    #: Set when the mapping kept this focal length at its start because refining it lost images.
    held_by_mapper: MapperHold | None = None
    #: Set when bundle adjustment moved it out of the plausible range (``sfm.run.flag_drift``).
    drift: FocalDrift | None = None
    #: Why the lens keeps the estimate from being determined (``sfm.lenses``), else None.
    lens_doubt: str | None = None
    #: Set when the mapping moved a determined value beyond its uncertainty (``sfm.run.flag_disagreement``).
    disagreement: MappedDisagreement | None = None
    #: Where a focal length from a smooth fit over a video's frames comes from, in words
    #: (``--camera zoom``, ``sfm.zoom.frame_calibrations``), else None: focal_length is the fit's.
    smooth_fit: str | None = None
    #: The mapper holds the prior from the start (a zoom fit's determined focal length).
    hold_prior: bool = False

    @property
    def used_estimates(self) -> list[Estimate]:
        return [e for e in self.estimates if e.used]

    @property
    def statement(self) -> str:
        """The camera's focal length in words: the estimate or why there is none, the prior or
        the given value used, and what the mapping did with it."""
        if self.disagreement is not None:
            d = self.disagreement
            text = (f"not determined: the triplets gave f = {self.focal_length:.1f} px +- {100 * self.rel_std:.2g} % from "
                    f"{len(self.used_estimates)} estimates, but bundle adjustment moved it to {d.mapped:.1f} px ({100 * d.change:+.1f} %, "
                    f"{d.sigmas:.0f} standard deviations): the images disagree")
        elif self.smooth_fit is not None:
            text = f"f = {self.focal_length:.1f} px +- {100 * self.rel_std:.2g} % from {self.smooth_fit}"
            text += "" if self.determined else ": not determined by these images"
            text += ", held by the mapper" if self.hold_prior else ", a start for bundle adjustment"
        elif self.determined:
            text = (f"f = {self.focal_length:.1f} px +- {100 * self.rel_std:.2g} % from {len(self.used_estimates)} "
                    "triplet estimates")
            if self.image_prior is not None:
                text += (f"; the {self.image_prior_source} is {self.image_prior:.1f} px "
                         f"({100 * (self.image_prior / self.focal_length - 1):+.1f} %)")
        else:
            text = f"focal length not determined by these images ({self._undetermined_because()})"
            if self.known_focal is None:
                text += f"; using the {self.prior_source}, {self.prior:.1f} px"
        if self.known_focal is not None:
            text += f"; the given focal length {self.known_focal:.1f} px is used and held"
        if self.held_by_mapper is not None:
            hold = self.held_by_mapper
            text += f"; held by the mapper (refined, it registered only {hold.registered_refined} of {hold.registrable} images)"
        if self.drift is not None:
            d = self.drift
            text += (f"; bundle adjustment moved it to {d.mapped:.0f} px ({d.mapped / d.image_side:.1f} x the image size, "
                     f"{d.sigmas:.0f} standard deviations from the triplets' estimate): not supported by the images, "
                     "the model is suspect")
        return text

    @property
    def prior_statement(self) -> str:
        """Where the mapper's prior comes from, and whether the mapper held it."""
        if self.held_by_mapper is None:
            return self.prior_source
        hold = self.held_by_mapper
        return (f"{self.prior_source}; held by the mapper (with it refined, bundle adjustment registered "
                f"{hold.registered_refined} of {hold.registrable} images, held {hold.registered_held})")

    def _undetermined_because(self) -> str:
        used, std = self.used_estimates, self.rel_std
        if self.lens_doubt is not None and self.focal_length is not None:
            return f"f = {self.focal_length:.1f} px +- {100 * std:.2g} % from the triplets is {self.lens_doubt}"
        if not self.estimates:
            return "no triplet containing it could be initialised"
        if std <= DETERMINED_STD and len(used) >= 2:
            return (f"its {len(used)} agreeing estimates, f = {self.focal_length:.1f} px +- {100 * std:.2g} %, all come from "
                    "unreliable triplets of nearly collinear camera centres")
        if std <= DETERMINED_STD:
            return f"one estimate, f = {self.focal_length:.1f} px +- {100 * std:.2g} %, from an unreliable triplet"
        return f"its {len(self.estimates)} triplet estimates give f = {self.focal_length:.1f} px only to +- {100 * std:.2g} %"


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    order = np.argsort(x)
    c = np.cumsum(w[order])
    return float(x[order][np.searchsorted(c, 0.5 * c[-1])])


def combine(estimates: list[Estimate]) -> tuple[float | None, float | None]:
    """Robust weighted mean of the log focal lengths (weights 1/sigma^2 about a weighted
    median, outliers beyond ``OUTLIER_SIGMAS`` dropped), and its relative standard deviation:
    the weighted harmonic mean of the estimates' variances, inflated by their excess scatter
    (Birge ratio). Not the mean's sqrt(1 / sum w), which credits n estimates with sqrt(n) more
    precision: a camera's triplets share its pairs (and their bias, e.g. a near-degenerate
    configuration's wrong basin, where several triplets agree on one wrong value), so they are
    counted as one. Marks the estimates used."""
    if not estimates:
        return None, None
    x = np.log([e.focal_length for e in estimates])
    s = np.array([min(max(e.rel_std, SIGMA_FLOOR), SIGMA_CAP) if np.isfinite(e.rel_std) else SIGMA_CAP for e in estimates])
    w = 1.0 / s**2
    centre = _weighted_median(x, w)
    spread = 1.4826 * float(np.median(np.abs(x - centre))) if len(x) >= 3 else 0.0
    keep = np.abs(x - centre) <= OUTLIER_SIGMAS * np.maximum(s, spread)
    mean = float(np.sum(w[keep] * x[keep]) / np.sum(w[keep]))
    std = float(np.sqrt(keep.sum() / np.sum(w[keep])))
    if keep.sum() > 1:
        chi2 = float(np.sum(w[keep] * (x[keep] - mean) ** 2)) / (keep.sum() - 1)
        std *= max(1.0, np.sqrt(chi2))
    for e, k in zip(estimates, keep):
        e.used = bool(k)
    return float(np.exp(mean)), std


def self_calibrate(triplets: list[TripletEstimate], image_sizes, *, groups=None, focal_prior=None,
                   shared_in_triplets: bool = False, image_priors=None, image_prior_source: str = "EXIF focal length",
                   lens_doubts=None) -> list[CameraCalibration]:
    """One ``CameraCalibration`` per group of images sharing a camera (default: one per
    image). ``shared_in_triplets``: the triplets were initialised with one focal length, so
    each counts once. Each estimate's standard deviation is that of the matches combined with
    the candidates' ambiguity, inflated for an unreliable triplet (``UNRELIABLE_INFLATION``).
    ``image_priors``: per image, the focal length its file carries (None where it has none),
    named by ``image_prior_source``; below the user's ``focal_prior``, above every guess.
    ``lens_doubts``: per image, why its lens keeps a focal length from being determined (None:
    it does not), ``sfm.lenses``."""
    groups = [[v] for v in range(len(image_sizes))] if groups is None else groups
    image_priors = [None] * len(image_sizes) if image_priors is None else list(image_priors)
    lens_doubts = [None] * len(image_sizes) if lens_doubts is None else list(lens_doubts)
    out = []
    for images in groups:
        members = set(images)
        ests = []
        for t in triplets:
            if t.focal_lengths is None:
                continue
            for k, v in enumerate(t.views):
                if v in members:
                    std = SIGMA_UNKNOWN if t.focal_std is None else t.focal_std[k]
                    # Candidates that explain the matches equally well spread the focal length
                    # over a range: half of it counts as a standard deviation.
                    spread = 0.0 if t.ambiguity is None else 0.5 * t.ambiguity[k]
                    std = float(np.hypot(std, spread)) * (1.0 if t.reliable else UNRELIABLE_INFLATION)
                    angle = t.min_centre_angle_deg
                    collinear = not t.reliable and angle is not None and angle < OPTIONS["collinear_angle_deg"]
                    ests.append(Estimate(t.views, t.focal_lengths[k], std, t.reliable, collinear=collinear))
                    if shared_in_triplets:
                        break  # one shared focal length per triplet
        focal, std = combine(ests)
        used = [e for e in ests if e.used]
        # One estimate alone must come from a reliable triplet; two or more must agree (Birge
        # ratio), and not all come from unreliable triplets of nearly collinear centres: those
        # leave the baselines' ratio to the tracks, and neighbouring ones share that weakness
        # (castle-P19's 13-16: four agreeing estimates each, 1.6-3.7 % off the truth).
        doubt = next((lens_doubts[v] for v in images if lens_doubts[v] is not None), None)
        determined = doubt is None and std is not None and std <= DETERMINED_STD and (
            any(e.reliable for e in used) or (len(used) >= 2 and not all(e.collinear for e in used)))
        size = max(max(image_sizes[v]) for v in images)
        cal = CameraCalibration(images, focal, std, determined, estimates=ests, lens_doubt=doubt)
        carried = [image_priors[v] for v in images if image_priors[v] is not None]
        if carried:
            cal.image_prior, cal.image_prior_source = float(np.median(carried)), image_prior_source
        if determined:
            cal.prior, cal.prior_source = focal, "self-calibrated"
        elif focal_prior is not None:
            cal.prior, cal.prior_source = float(focal_prior), "user prior"
        elif cal.image_prior is not None:
            cal.prior, cal.prior_source = cal.image_prior, image_prior_source
        elif focal is not None and PLAUSIBLE_FOCAL[0] <= focal / size <= PLAUSIBLE_FOCAL[1]:
            cal.prior, cal.prior_source = focal, "undetermined estimate, a start for bundle adjustment only"
        else:
            cal.prior, cal.prior_source = DEFAULT_FOCAL_FACTOR * size, f"default guess {DEFAULT_FOCAL_FACTOR} x image size"
        out.append(cal)
    return out
