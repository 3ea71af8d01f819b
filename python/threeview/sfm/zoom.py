"""A zooming video's focal length as a smooth function of the frame index (``--camera zoom``).

The keyframes' self-calibrated focal lengths (``calibration.self_calibrate``, one camera per
keyframe: an estimate and a relative standard deviation each) are fitted in log focal length by
a penalised piecewise-linear spline (a P-spline of degree 1: knots evenly spaced in frames, a
penalty on the second differences of the knot values), weighted by 1/sigma^2, its smoothing
chosen by generalised cross-validation, estimates farther than ``OUTLIER_SIGMAS`` from the fit
dropped and the fit redone. The fit gives every frame, keyframe or not, a focal length and a
standard deviation (the penalised fit's posterior covariance, inflated by the residuals' excess
scatter); a frame's focal length is *determined* where that standard deviation and the nearby
estimates' own are at most ``DETERMINED_STD`` (``ZoomFit.determined``). The video zooms when one constant focal length
does not explain the estimates, by two tests significant at ``ZOOM_P_VALUE``: a chi-square test
of the constant with the estimates' own standard deviations, and an F-test of the smooth fit
against it; and when the fit changes by at least ``ZOOM_MIN_CHANGE`` over the video. The F-test
alone is fooled by neighbouring keyframes' estimates, which share image pairs and wander
together: a rendered fixed-focal video's 75 keyframes, 1.2 % apart in log with standard
deviations of 2.4 %, gave F = 16, p = 5e-16 for a 4 % "zoom"; the chi-square's sum over the
estimates keeps its mean under such correlation. A video that does not zoom is mapped as one
camera (``--camera single``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidInputError
from .calibration import DETERMINED_STD, OUTLIER_SIGMAS, SIGMA_CAP, SIGMA_FLOOR, CameraCalibration

#: The smooth fit must beat one constant focal length at this significance (F-test) to call the
#: video zooming. The test is anti-conservative, its smoothing chosen on the same estimates: of
#: 1000 constant focal lengths (50 estimates, noise 0.3, 1 or 3 %) a nominal 1e-3 called 9
#: zooming at each noise, 1e-4 none (fit_zoom on estimates 6 frames apart; tests/test_sfm_zoom.py
#: checks the rate); every ramp of ``synthetic.zoom_focal`` is still found at 1-2 % noise.
ZOOM_P_VALUE = 1e-4
#: ... and change the focal length by at least this over the video (relative): the 2 % beyond
#: which a determined focal length counts as wrong (``calibration.DISAGREEMENT``); a smaller
#: change is within what one camera's bundle adjustment absorbs.
ZOOM_MIN_CHANGE = 0.02
#: Frames where the fitted focal length changes faster than this per frame are zoom segments:
#: over the mapping's window of 8 frames, 0.1 % a frame is under the 1 % of a determined focal
#: length, so slower drift is no zoom worth naming.
ZOOM_RATE = 0.001
#: Keyframe spacings between knots: with a knot per keyframe the fit can interpolate every
#: estimate, and generalised cross-validation, whose denominator vanishes there, picks that
#: (a 1 %-noise ramp of 50 estimates: 50 effective degrees of freedom, no zoom found).
KNOT_SPACING = 2
#: Most knots of the spline: beyond ~100 the penalty, not the knots, sets the smoothness.
MAX_KNOTS = 100
#: Smoothing parameters tried by generalised cross-validation (log-spaced; the penalty is on the
#: second differences of log focal lengths at the knots).
LAMBDAS = np.logspace(-3, 9, 49)
#: Rounds of outlier rejection at most (each refits on the estimates kept).
MAX_ROUNDS = 5
#: Fewest keyframe estimates for a fit: two knots and a residual degree of freedom beyond them.
MIN_ESTIMATES = 4


@dataclass
class ZoomFit:
    """The fitted log focal length: knot frames and values, their covariance, the test."""

    knots: np.ndarray  # frame indices of the knots
    values: np.ndarray  # log focal length at the knots
    cov: np.ndarray  # covariance of ``values``
    frames: np.ndarray  # the estimates' frame indices
    log_focal: np.ndarray  # the estimates (log pixels)
    sigma: np.ndarray  # their standard deviations (log)
    used: np.ndarray  # bool: kept by the outlier rule
    edf: float  # effective degrees of freedom of the fit (trace of its hat matrix)
    birge: float  # the residuals' excess scatter (>= 1), applied to ``cov``
    f_statistic: float  # smooth fit against a constant
    p_value: float
    chi2_constant: float  # of one constant focal length with the estimates' own standard deviations
    p_constant: float  # its chi-square test
    change: float  # max / min - 1 of the fitted focal length over the frames
    zooms: bool

    def at(self, frames) -> tuple[np.ndarray, np.ndarray]:
        """(focal length in pixels, relative standard deviation) at ``frames``."""
        B = _basis(np.asarray(frames, float), self.knots)
        std = np.sqrt(np.einsum("ij,jk,ik->i", B, self.cov, B))
        return np.exp(B @ self.values), std

    def determined(self, frames) -> np.ndarray:
        """Per frame, whether its focal length is determined: the fit's standard deviation there
        and the median of the nearby keyframe estimates' own (within a knot spacing) both at
        most ``DETERMINED_STD``. The fit's alone credits neighbouring estimates as independent,
        which they are not (they share image pairs and wander together): on a rendered 300-frame
        zoom every frame it called determined was 1.6-3 % off (issue 33)."""
        frames = np.asarray(frames, float)
        _, std = self.at(frames)
        spacing = float(np.median(np.diff(self.knots))) if len(self.knots) > 1 else np.inf
        near = np.abs(frames[:, None] - self.frames[None, self.used]) <= spacing
        own = np.array([np.median(self.sigma[self.used][row]) if row.any() else np.inf for row in near])
        return (std <= DETERMINED_STD) & (own <= DETERMINED_STD)

    def segments(self, frames) -> list[dict]:
        """The zoom segments among ``frames`` (sorted): runs where the fitted focal length changes
        faster than ``ZOOM_RATE`` a frame, by at least ``ZOOM_MIN_CHANGE`` in all and by more than
        ``OUTLIER_SIGMAS`` of the fit's standard deviations at its ends (the fit's wiggles in a
        hold are no zoom), each with its first and last frame and focal length."""
        frames = np.asarray(frames)
        if not self.zooms or len(frames) < 2:
            return []
        focal, std = self.at(frames)
        rate = np.gradient(np.log(focal), frames)
        moving = np.abs(rate) > ZOOM_RATE
        out, start = [], None
        for k, m in enumerate([*moving, False]):
            if m and start is None:
                start = k
            elif not m and start is not None:
                a, b = start, k - 1
                change = abs(np.log(focal[b] / focal[a]))
                if change >= max(np.log1p(ZOOM_MIN_CHANGE), OUTLIER_SIGMAS * np.hypot(std[a], std[b])):
                    out.append({"first_frame": int(frames[a]), "last_frame": int(frames[b]), "focal_from": float(focal[a]),
                                "focal_to": float(focal[b]), "direction": "in" if focal[b] > focal[a] else "out"})
                start = None
        return out

    def statement(self) -> str:
        """Whether the video zooms, in words."""
        if self.zooms:
            return (f"the video zooms: the focal length changes by {100 * self.change:.0f} % over the video, a smooth fit of "
                    f"{int(self.used.sum())} keyframe estimates beats one constant focal length (F = {self.f_statistic:.1f}, "
                    f"p = {self.p_value:.1g})")
        n = int(self.used.sum())
        if self.p_constant >= ZOOM_P_VALUE:
            why = (f"one constant explains them within their standard deviations: chi-square {self.chi2_constant:.1f} for "
                   f"{n - 1} degrees of freedom, p = {self.p_constant:.2g}")
        elif self.p_value >= ZOOM_P_VALUE:
            why = f"p = {self.p_value:.2g} against one constant, above {ZOOM_P_VALUE:g}"
        else:
            why = f"its change, {100 * self.change:.1f} %, is under {100 * ZOOM_MIN_CHANGE:g} %"
        return f"the focal length does not change: the smooth fit of {int(self.used.sum())} keyframe estimates is not a zoom ({why})"

    def report(self, frames) -> dict:
        focal, std = self.at(frames)
        return {"zooms": bool(self.zooms), "statement": self.statement(), "f_statistic": self.f_statistic, "p_value": self.p_value,
                "chi2_constant": self.chi2_constant, "p_constant": self.p_constant,
                "change": self.change, "effective_degrees_of_freedom": self.edf, "birge_ratio": self.birge,
                "segments": self.segments(frames),
                "keyframe_estimates": [{"frame": int(t), "focal_length": float(np.exp(x)), "rel_std": float(s), "used": bool(u)}
                                       for t, x, s, u in zip(self.frames, self.log_focal, self.sigma, self.used)],
                "frames": [{"frame": int(t), "focal_length": float(f), "rel_std": float(s), "determined": bool(d)}
                           for t, f, s, d in zip(frames, focal, std, self.determined(frames))]}


def _basis(t: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Hat functions of a piecewise-linear spline on ``knots`` at ``t`` (clamped to the ends)."""
    t = np.clip(t, knots[0], knots[-1])
    k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    u = (t - knots[k]) / (knots[k + 1] - knots[k])
    B = np.zeros((len(t), len(knots)))
    B[np.arange(len(t)), k] = 1 - u
    B[np.arange(len(t)), k + 1] = u
    return B


def _penalised(B, x, w, P, lam):
    """The weighted penalised least-squares fit: (values, its normal matrix's inverse, hat trace)."""
    A = B.T @ (w[:, None] * B)
    inv = np.linalg.inv(A + lam * P)
    values = inv @ (B.T @ (w * x))
    return values, inv, float(np.trace(inv @ A))


def fit_zoom(frames, focal_lengths, rel_std, span: tuple[int, int]) -> ZoomFit:
    """The smooth fit of the log focal lengths ``focal_lengths`` (pixels, relative standard
    deviations ``rel_std``) at the frame indices ``frames``, over the frames ``span`` = (first,
    last), and the zoom test (module doc)."""
    t = np.asarray(frames, float)
    f = np.asarray(focal_lengths, float)
    if len(t) < MIN_ESTIMATES:
        raise InvalidInputError(f"invalid camera: 'zoom' needs at least {MIN_ESTIMATES} keyframe focal estimates, "
                                f"the triplets gave {len(t)}", "camera")
    if not (np.all(np.isfinite(f)) and np.all(f > 0) and len(f) == len(t) == len(rel_std)):
        raise InvalidInputError("invalid focal estimates: expected one positive focal length per frame", "focal_lengths")
    x = np.log(f)
    s = np.clip(np.nan_to_num(np.asarray(rel_std, float), nan=SIGMA_CAP, posinf=SIGMA_CAP), SIGMA_FLOOR, SIGMA_CAP)
    w = 1.0 / s**2
    spacing = KNOT_SPACING * max(float(np.median(np.diff(np.unique(t)))) if len(np.unique(t)) > 1 else 1.0, 1.0)
    n_knots = int(np.clip(np.ceil((span[1] - span[0]) / spacing) + 1, 2, MAX_KNOTS))
    knots = np.linspace(span[0], max(span[1], span[0] + 1), n_knots)
    B = _basis(t, knots)
    D = np.diff(np.eye(n_knots), 2, axis=0)
    P = D.T @ D
    used = np.ones(len(t), bool)
    for _ in range(MAX_ROUNDS):
        n = int(used.sum())
        best = None
        for lam in LAMBDAS:
            values, inv, edf = _penalised(B[used], x[used], w[used], P, lam)
            rss = float(np.sum(w[used] * (x[used] - B[used] @ values) ** 2))
            gcv = n * rss / max(n - edf, 0.5) ** 2
            if best is None or gcv < best[0]:
                best = (gcv, values, inv, edf, rss)
        _, values, inv, edf, rss = best
        fitted = B @ values
        fit_sd = np.sqrt(np.einsum("ij,jk,ik->i", B, inv, B))
        resid = x - fitted
        spread = 1.4826 * float(np.median(np.abs(resid[used])))
        keep = np.abs(resid) <= OUTLIER_SIGMAS * np.maximum(np.hypot(s, fit_sd), spread)
        if np.array_equal(keep, used) or keep.sum() < MIN_ESTIMATES:
            break
        used = keep
    n = int(used.sum())
    birge = max(1.0, float(np.sqrt(rss / max(n - edf, 1.0))))
    mean = float(np.sum(w[used] * x[used]) / np.sum(w[used]))
    chi2_const = float(np.sum(w[used] * (x[used] - mean) ** 2))
    dof_fit, dof_rest = max(edf - 1.0, 1e-9), max(n - edf, 1e-9)
    f_stat = max(0.0, (chi2_const - rss) / dof_fit) / max(rss / dof_rest, 1e-300)
    from scipy.stats import chi2 as chi2_dist, f as f_dist

    p_constant = float(chi2_dist.sf(chi2_const, n - 1))
    p_value = float(f_dist.sf(f_stat, dof_fit, dof_rest)) if edf > 1.0 + 1e-6 else 1.0
    grid = _basis(np.arange(span[0], span[1] + 1, dtype=float), knots) @ values
    change = float(np.expm1(grid.max() - grid.min()))
    zooms = p_value < ZOOM_P_VALUE and p_constant < ZOOM_P_VALUE and change >= ZOOM_MIN_CHANGE
    return ZoomFit(knots, values, inv * birge**2, t, x, s, used, edf, birge, float(f_stat), p_value, chi2_const, p_constant, change,
                   zooms)


def fit_video_zoom(calibrations: list[CameraCalibration], frame_indices, between) -> ZoomFit:
    """``fit_zoom`` of a video's keyframes calibrated one camera each (``calibrations[v]`` of
    keyframe ``v`` at frame ``frame_indices[v]``), over every frame mapped (keyframes and
    ``between``); a keyframe the triplets give no focal length is left out."""
    have = [(f, c) for f, c in zip(frame_indices, calibrations) if c.focal_length is not None and c.rel_std is not None]
    every = [*frame_indices, *between]
    return fit_zoom([f for f, _ in have], [c.focal_length for _, c in have], [c.rel_std for _, c in have],
                    (min(every), max(every)))


def frame_calibrations(fit: ZoomFit, keyframe_calibrations: list[CameraCalibration], frame_indices, between,
                       n_keyframes: int) -> list[CameraCalibration]:
    """One camera per mapped frame (the keyframes first, image ``v``; then ``between[k]``, image
    ``n_keyframes + k``), its focal length the fit's at its frame: determined where the fit's
    standard deviation and its nearby estimates' are at most ``DETERMINED_STD`` (``ZoomFit.determined``), held by the mapper either way: where
    the fit does not determine it, bundle adjustment does not either (``synthetic.zoom_video(80,
    (320, 240), focal=(280, 560, 360))``, measured for issue 33: refined from the fit, those
    frames came out 13 % off the truth at the median, 73 % at worst; the fit there is 0.9 %,
    2.5 %). A keyframe keeps its own triplet estimates for the report."""
    frames = [*frame_indices, *between]
    focal, std = fit.at(frames)
    source = f"the zoom fit of {int(fit.used.sum())} keyframe estimates"
    out = []
    for v, (f, s, determined) in enumerate(zip(focal, std, fit.determined(frames))):
        determined = bool(determined)
        own = keyframe_calibrations[v].estimates if v < n_keyframes else []
        out.append(CameraCalibration([v], float(f), float(s), determined, prior=float(f), prior_source=source, estimates=own,
                                     smooth_fit=source, hold_prior=True))
    return out
