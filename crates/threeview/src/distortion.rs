//! Radial lens distortion self-calibrated from pairwise matches, before the three-view
//! decomposition. The paper's method (Secs. 2-3) assumes pinhole cameras: on a distorting lens
//! the F's of raw pixels absorb part of the distortion and the focal lengths decomposed from
//! them are biased (a compact camera's 8-26 %, docs/lens.md). So the distortion is estimated
//! first, from the pairs alone, and the triplets run on undistorted points.
//!
//! The model is Fitzgibbon's one-parameter division model (A. Fitzgibbon, "Simultaneous linear
//! estimation of multiple view geometry and lens distortion", CVPR 2001): a distorted point `d`
//! undistorts in closed form to `c + (d - c) / (1 + lambda |d - c|^2 / s^2)` about the centre
//! `c` (the principal point), with `s` a fixed scale (the half diagonal of the image, so that
//! `lambda` is about the relative radial shift at the corners). A pinhole image satisfies
//! epipolar geometry exactly and a distorted one does not, so `lambda` is the minimiser of the
//! pairs' epipolar residuals with each pair's F refitted for it (the F's profiled out): one
//! parameter shared by every pair of one lens, found by a grid scan and a golden-section search.
//! The residuals are measured where the noise is, in the observed pixels, and each F is fitted
//! to them; the search restarts from its own answer until its inliers stop pulling it back; the
//! uncertainty is the least squares' curvature, widened by the pairs' disagreement and by a
//! search that did not settle (docs/lens.md, docs/lens_verdict.md for how often it is right).
//! Fitzgibbon solves the same problem linearly (a quadratic eigenvalue problem of 9 points);
//! the profile is slower but uses every match, and its curvature gives `lambda`'s uncertainty.

use crate::error::{Error, Result};
use crate::fundamental::{eight_point, sampson_fundamental};
use crate::ransac::{find_fundamental, RansacOptions};
use crate::sampson::sampson;
use crate::views::{PairMatches, PairPixels};
use nalgebra::{Matrix3, Vector3};

/// The division model of one lens: `lambda` about `centre`, radii measured in units of `scale`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Division {
    pub lambda: f64,
    pub centre: [f64; 2],
    /// Pixels; [`half_diagonal`] of the image by convention.
    pub scale: f64,
}

/// Half the diagonal of a `width` x `height` image (pixels): the division model's scale.
pub fn half_diagonal(width: f64, height: f64) -> f64 {
    0.5 * width.hypot(height)
}

impl Division {
    pub fn new(lambda: f64, centre: [f64; 2], scale: f64) -> Result<Self> {
        if !lambda.is_finite() {
            return Err(Error::invalid("lambda", format!("{lambda} is not finite")));
        }
        if !(centre[0].is_finite() && centre[1].is_finite()) {
            return Err(Error::invalid("centre", "is not finite"));
        }
        if !(scale.is_finite() && scale > 0.0) {
            return Err(Error::invalid(
                "scale",
                format!("{scale} is not a positive length in pixels"),
            ));
        }
        Ok(Division {
            lambda,
            centre,
            scale,
        })
    }

    /// The pinhole point of the distorted pixel `d`.
    pub fn undistort(&self, d: [f64; 2]) -> [f64; 2] {
        let (x, y) = (d[0] - self.centre[0], d[1] - self.centre[1]);
        let k = 1.0 + self.lambda * (x * x + y * y) / (self.scale * self.scale);
        [self.centre[0] + x / k, self.centre[1] + y / k]
    }

    /// The distorted pixel of the pinhole point `u`: the root of `lambda rho_u rho^2 - rho +
    /// rho_u = 0` (`rho = r_d / s`, `rho_u = r_u / s`) nearest the pinhole radius; `None` where
    /// there is none (a pincushion's undistortion reaches no radius beyond `s / (2 sqrt(lambda))`).
    pub fn distort(&self, u: [f64; 2]) -> Option<[f64; 2]> {
        let (x, y) = (u[0] - self.centre[0], u[1] - self.centre[1]);
        let ru = x.hypot(y) / self.scale;
        let disc = 1.0 - 4.0 * self.lambda * ru * ru;
        if disc < 0.0 {
            return None;
        }
        // rho = 2 ru / (1 + sqrt(disc)): the small root, stable as lambda -> 0.
        let k = 2.0 / (1.0 + disc.sqrt());
        Some([self.centre[0] + x * k, self.centre[1] + y * k])
    }

    /// The Jacobian of [`Division::undistort`] at the distorted pixel `d`, `[[du/dx, du/dy],
    /// [dv/dx, dv/dy]]`: `I / k - 2 lambda (d - c)(d - c)^T / (s^2 k^2)`, `k = 1 + lambda |d - c|^2 / s^2`.
    pub fn undistort_jacobian(&self, d: [f64; 2]) -> [[f64; 2]; 2] {
        let (x, y) = (d[0] - self.centre[0], d[1] - self.centre[1]);
        let s2 = self.scale * self.scale;
        let k = 1.0 + self.lambda * (x * x + y * y) / s2;
        let (a, b) = (1.0 / k, -2.0 * self.lambda / (s2 * k * k));
        [[a + b * x * x, b * x * y], [b * x * y, a + b * y * y]]
    }

    /// How far the model moves a point at `radius` pixels from the centre (pixels, signed:
    /// negative towards the centre).
    pub fn shift_at(&self, radius: f64) -> f64 {
        let rho2 = (radius / self.scale).powi(2);
        radius / (1.0 + self.lambda * rho2) - radius
    }
}

/// Options of [`estimate_division`].
#[derive(Debug, Clone, Copy)]
pub struct DivisionOptions {
    /// The range of `lambda` scanned. -0.5 is a strong barrel (a corner moved by half its
    /// radius); beyond +-1 the model folds back inside the image.
    pub range: (f64, f64),
    /// Grid points of the first scan; the search then narrows around the best of them.
    pub grid: usize,
    /// The search ends when its bracket is narrower than this.
    pub tolerance: f64,
    /// The least Sampson error (pixels) above which a match counts as an outlier, its cost capped
    /// there; the threshold used is the larger of this and three times the matches' noise.
    pub inlier_px: f64,
    /// Matches per pair used (an even subsample of more): the profile costs a RANSAC and an F
    /// fit per pair and evaluation.
    pub max_matches_per_pair: usize,
}

impl Default for DivisionOptions {
    fn default() -> Self {
        DivisionOptions {
            range: (-0.5, 0.3),
            grid: 17,
            tolerance: 2e-4,
            inlier_px: 1.5,
            max_matches_per_pair: 600,
        }
    }
}

/// The distortion the pairs show, with what it explains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DivisionEstimate {
    pub model: Division,
    /// Standard deviation of `lambda` from the profile's curvature and the residuals' scale,
    /// times `pair_dispersion` where that exceeds 1, and with the last move of a search that had
    /// not settled when its restarts ran out added in quadrature; infinite when the profile is
    /// flat (the pairs do not determine it).
    pub lambda_std: f64,
    /// How far the pairs' own lambdas scatter about the joint one, in their own standard
    /// deviations (the Birge ratio, sqrt(chi^2 / (P - 1))); NaN with fewer than two pairs.
    pub pair_dispersion: f64,
    /// Root mean square Sampson error of the inliers at `lambda` (pixels), and of the same
    /// matches with no distortion removed.
    pub rms_px: f64,
    pub rms_px_pinhole: f64,
    /// Inliers (Sampson error below `inlier_px`) at `lambda`, and with no distortion removed.
    pub inliers: usize,
    pub inliers_pinhole: usize,
    /// Profile evaluations made.
    pub evaluations: usize,
}

/// A pair's matches undistorted by a model, with each point's undistortion Jacobian: what the
/// F fit and the errors in observed pixels both need, computed once per pair and lambda.
struct Undistorted {
    points: PairPixels,
    jacobians: (Vec<[[f64; 2]; 2]>, Vec<[[f64; 2]; 2]>),
}

fn undistorted(pair: &PairPixels, model: &Division) -> Undistorted {
    let jacobians = |points: &[[f64; 2]]| points.iter().map(|p| model.undistort_jacobian(*p)).collect::<Vec<_>>();
    Undistorted {
        points: pair.0.iter().zip(&pair.1).map(|(p, q)| (model.undistort(*p), model.undistort(*q))).unzip(),
        jacobians: (jacobians(&pair.0), jacobians(&pair.1)),
    }
}

impl Undistorted {
    /// The matches where `mask` is set.
    fn pick(&self, mask: &[bool]) -> Undistorted {
        let keep = |v: &[[[f64; 2]; 2]]| v.iter().zip(mask).filter(|(_, k)| **k).map(|(j, _)| *j).collect();
        Undistorted { points: pick(&self.points, mask), jacobians: (keep(&self.jacobians.0), keep(&self.jacobians.1)) }
    }

    /// The Sampson errors (absolute) of the matches to `f`, the F of their undistorted points, in
    /// the observed pixels: the epipolar residual's gradient is taken through the undistortion's
    /// Jacobian. Measured in undistorted pixels, errors would shrink wherever a lambda > 0 shrinks
    /// the image's edges, and the profile would prefer such a lambda on pinhole images (a rendered
    /// video: +0.079 +- 0.0004, its pairs alone 0.00-0.32).
    fn sampson_errors(&self, f: &Matrix3<f64>) -> Vec<f64> {
        let ((a, b), (ja, jb)) = (&self.points, &self.jacobians);
        a.iter()
            .zip(b)
            .zip(ja.iter().zip(jb))
            .map(|((p, q), (jp, jq))| {
                sampson(f, &Vector3::new(p[0], p[1], 1.0), &Vector3::new(q[0], q[1], 1.0))
                    .and_then(|s| s.error_through(jp, jq))
                    .map_or(f64::INFINITY, f64::abs)
            })
            .collect()
    }

    /// The F that minimises the errors of [`Undistorted::sampson_errors`], started from `start` (a
    /// neighbouring lambda's F of the same pair) or else from the 8-point F. A warm start makes the
    /// profile continuous in lambda and cheap (EFNS refitted from scratch at each lambda jumped
    /// between solutions on short-baseline pairs); fitting in undistorted pixels instead would
    /// weight the matches unlike their noise, increasingly so with abs(lambda), and shrink the
    /// estimate towards 0 (random worlds: -0.218 estimated -0.192, +0.100 as +0.086).
    fn fitted(&self, start: Option<&Matrix3<f64>>) -> Option<Matrix3<f64>> {
        let (a, b) = &self.points;
        if a.len() < 8 {
            return None;
        }
        let start = match start {
            Some(f) => *f,
            None => eight_point(a, b).ok()?,
        };
        sampson_fundamental(a, b, &start, Some((&self.jacobians.0, &self.jacobians.1))).ok()
    }
}

/// The matches of `pair` where `mask` is set.
fn pick(pair: &PairPixels, mask: &[bool]) -> PairPixels {
    mask.iter().zip(pair.0.iter().zip(&pair.1)).filter(|(k, _)| **k).map(|(_, (x, y))| (*x, *y)).unzip()
}

/// One pair's state along the profile: its inliers and their F (None: it could not be fitted).
#[derive(Clone)]
struct PairFit {
    inliers: Vec<bool>,
    f: Option<Matrix3<f64>>,
}

/// The robust epipolar cost of the pairs undistorted by `lambda`: each pair's F fitted to the
/// inliers of `start`, from its F, its inliers re-selected by their Sampson errors and the F
/// refitted to them, the squared errors capped at `tau^2` (a pair that cannot be fitted costs
/// `tau^2` a match). Returns (cost, each pair's fit). Starting from a neighbouring lambda's
/// fits rather than a RANSAC per evaluation makes the cost a deterministic, nearly continuous
/// function of lambda: the RANSACs' random shortfalls made it jump by up to 40 % between
/// neighbouring lambdas.
fn robust_profile(pairs: &[PairPixels], model: &Division, tau: f64, start: &[PairFit]) -> (f64, Vec<PairFit>) {
    let mut cost = 0.0;
    let mut fits = Vec::with_capacity(pairs.len());
    for (pair, from) in pairs.iter().zip(start) {
        let u = undistorted(pair, model);
        let mut fit = from.clone();
        let mut errors = None;
        for _ in 0..2 {
            let Some(f) = u.pick(&fit.inliers).fitted(fit.f.as_ref()) else {
                (fit.f, errors) = (None, None);
                break;
            };
            let e = u.sampson_errors(&f);
            fit = PairFit { inliers: e.iter().map(|e| *e < tau).collect(), f: Some(f) };
            errors = Some(e);
        }
        cost += errors.map_or(tau * tau * pair.0.len() as f64, |e| e.iter().map(|e| e.min(tau).powi(2)).sum::<f64>());
        fits.push(fit);
    }
    (cost, fits)
}

/// Where the profile's robust phase starts at `model`: each pair's F by a seeded LO-RANSAC on
/// its matches undistorted by `model` (threshold `least`), the outlier threshold `max(least, 3
/// sigma)` with `sigma` the matches' noise (1.4826 times the median absolute Sampson error under
/// those F's, of the matches within three times that of all: robust to fewer than half
/// outliers), and each pair's inliers re-selected by it.
/// A threshold near the noise would truncate the inliers' errors, and the inliers selected at
/// one lambda would pull the profile towards it (random worlds at 1.1-1.8 px of noise and the
/// 1.5 px default: errors of 4-9 standard deviations). A pair RANSAC cannot fit starts with every
/// match and no F.
fn start_fits(pairs: &[PairPixels], model: &Division, least: f64) -> (Vec<PairFit>, f64) {
    let ransac = RansacOptions { threshold: least, refine: false, ..Default::default() };
    let mut fits = Vec::with_capacity(pairs.len());
    let mut errors = Vec::with_capacity(pairs.len());
    for pair in pairs {
        let u = undistorted(pair, model);
        match find_fundamental(&u.points.0, &u.points.1, &ransac) {
            Ok(r) => {
                errors.push(Some(u.sampson_errors(&r.f)));
                fits.push(PairFit { inliers: r.inliers, f: Some(r.f) });
            }
            Err(_) => {
                errors.push(None);
                fits.push(PairFit { inliers: vec![true; pair.0.len()], f: None });
            }
        }
    }
    let mut pooled: Vec<f64> = errors.iter().flatten().flatten().copied().filter(|e| e.is_finite()).collect();
    if pooled.is_empty() {
        return (fits, least);
    }
    let mid = pooled.len() / 2;
    let median = *pooled.select_nth_unstable_by(mid, f64::total_cmp).1;
    // The median of every match overstates the noise by the outliers' share (27 % of them: 1.5x,
    // and the threshold then let in outliers that biased lambda); the median of the matches within
    // three of those sigmas is nearly the inliers' alone.
    let mut within: Vec<f64> = pooled.into_iter().filter(|e| *e < 3.0 * 1.4826 * median).collect();
    let mid = within.len() / 2;
    let median = if within.is_empty() { median } else { *within.select_nth_unstable_by(mid, f64::total_cmp).1 };
    let tau = least.max(3.0 * 1.4826 * median);
    for (fit, e) in fits.iter_mut().zip(errors) {
        if let Some(e) = e {
            fit.inliers = e.iter().map(|e| *e < tau).collect();
        }
    }
    (fits, tau)
}

/// The epipolar cost of fixed inlier sets undistorted by `lambda`, each pair's F refitted from
/// its `start`: smooth in `lambda` (no match enters or leaves). Returns each pair's (sum of
/// squared Sampson errors, matches), (0, 0) for a pair that cannot be fitted.
fn inlier_profile(inliers: &[PairPixels], start: &[Option<Matrix3<f64>>], model: &Division) -> Vec<(f64, usize)> {
    inliers
        .iter()
        .zip(start)
        .map(|(pair, from)| {
            let u = undistorted(pair, model);
            match u.fitted(from.as_ref()) {
                Some(f) => (u.sampson_errors(&f).iter().map(|e| e * e).sum::<f64>(), pair.0.len()),
                None => (0.0, 0),
            }
        })
        .collect()
}

fn total(costs: &[(f64, usize)]) -> (f64, usize) {
    costs.iter().fold((0.0, 0), |(c, n), (ck, nk)| (c + ck, n + nk))
}

/// The minimum and the variance of a least-squares cost from its values at `lambda + k h`, k = -2..2:
/// the parabola through them (linear coefficient `sum k c_k / 10`, quadratic `sum (k^2 - 2) c_k / 14`),
/// the variance `sigma^2 / J^T J` with `J^T J` half the curvature and `sigma^2 = c_0 / dof`.
/// None where the parabola is not convex or a cost is not finite.
fn parabola(costs: [f64; 5], lambda: f64, h: f64, dof: f64) -> Option<(f64, f64)> {
    let ks = [-2.0, -1.0, 0.0, 1.0, 2.0];
    let linear = ks.iter().zip(costs).map(|(k, c)| k * c).sum::<f64>() / 10.0;
    let quadratic = ks.iter().zip(costs).map(|(k, c)| (k * k - 2.0) * c).sum::<f64>() / 14.0;
    // An infinite cost (a match whose error is undefined at some lambda) would pass for curvature.
    (costs.iter().all(|c| c.is_finite()) && quadratic > 0.0)
        .then(|| (lambda - h * linear / (2.0 * quadratic), costs[2] / dof * h * h / quadratic))
}

/// Restarts of the robust search from its own answer, at most (each a RANSAC per pair and a
/// golden section): each recovers 60-80 % of what is left (random worlds), so four leave a few
/// per cent of it. More do not help where the robust cost has minima ~0.01 apart (forward
/// motion: twelve restarts cycled between -0.235, -0.244 and -0.256 for a true -0.239).
const MAX_RESTARTS: usize = 4;

/// Golden-section minimum of `cost` in `[a, b]` to `tolerance`.
fn golden(mut cost: impl FnMut(f64) -> f64, (mut a, mut b): (f64, f64), tolerance: f64) -> f64 {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut x1, mut x2) = (b - g * (b - a), a + g * (b - a));
    let (mut c1, mut c2) = (cost(x1), cost(x2));
    while b - a > tolerance {
        if c1 <= c2 {
            b = x2;
            (x2, c2) = (x1, c1);
            x1 = b - g * (b - a);
            c1 = cost(x1);
        } else {
            a = x1;
            (x1, c1) = (x2, c2);
            x2 = a + g * (b - a);
            c2 = cost(x2);
        }
    }
    0.5 * (a + b)
}

/// The division model shared by the `pairs` (each pair's matches, outliers allowed, in the
/// pixels of images of one lens with distortion centre `centre` and scale `scale`) that
/// minimises their robust epipolar cost with every F refitted (the profile of the F's):
/// 1. a grid over `opts.range` swept outwards from 0 and a golden section on the capped cost,
///    the outlier threshold `max(inlier_px, 3 sigma)` of the matches' noise;
/// 2. restarts from the answer, each pair's RANSAC on the points undistorted by it (at most
///    four);
/// 3. the inliers held, a golden section on their least squares; five more evaluations give
///    the curvature and each pair's own minimum (`pair_dispersion`).
///
/// Errors: `InvalidInput` for bad options or points, or when no pair has 16 matches.
pub fn estimate_division(
    pairs: &[PairMatches<'_>],
    centre: [f64; 2],
    scale: f64,
    opts: &DivisionOptions,
) -> Result<DivisionEstimate> {
    let (lo, hi) = opts.range;
    if !(lo.is_finite() && hi.is_finite() && lo < hi && lo > -1.0 && hi < 1.0) {
        return Err(Error::invalid(
            "range",
            format!("({lo}, {hi}) is not an interval inside (-1, 1)"),
        ));
    }
    if opts.grid < 3
        || !(opts.tolerance > 0.0)
        || !(opts.inlier_px > 0.0)
        || opts.max_matches_per_pair < 16
    {
        return Err(Error::invalid(
            "options",
            "grid >= 3, tolerance > 0, inlier_px > 0 and max_matches_per_pair >= 16 are needed",
        ));
    }
    Division::new(0.0, centre, scale)?;
    let mut used = Vec::new();
    for (k, pair) in pairs.iter().enumerate() {
        if pair.points_i.len() != pair.points_j.len() {
            return Err(Error::invalid(
                format!("pairs[{k}]"),
                "points_i and points_j differ in length",
            ));
        }
        if pair
            .points_i
            .iter()
            .chain(pair.points_j)
            .any(|p| !(p[0].is_finite() && p[1].is_finite()))
        {
            return Err(Error::invalid(
                format!("pairs[{k}]"),
                "a point is not finite",
            ));
        }
        if pair.points_i.len() < 16 {
            continue;
        }
        let stride = pair.points_i.len().div_ceil(opts.max_matches_per_pair);
        used.push((
            pair.points_i
                .iter()
                .step_by(stride)
                .copied()
                .collect::<Vec<_>>(),
            pair.points_j
                .iter()
                .step_by(stride)
                .copied()
                .collect::<Vec<_>>(),
        ));
    }
    if used.is_empty() {
        let most = pairs.iter().map(|p| p.points_i.len()).max().unwrap_or(0);
        return Err(Error::invalid(
            "pairs",
            format!("no pair has 16 matches (the most: {most})"),
        ));
    }
    let model = |lambda: f64| Division { lambda, centre, scale };
    let mut evaluations = 0;
    // 1. Where the robust cost is least: a grid swept outwards from lambda = 0 (each point
    // starting from its inner neighbour's fits, so that a strong distortion's inliers grow in as
    // the sweep nears it), then a golden section between the best's neighbours.
    let (raw, mut tau) = start_fits(&used, &model(0.0), opts.inlier_px);
    let grid: Vec<f64> = (0..opts.grid).map(|k| lo + (hi - lo) * k as f64 / (opts.grid - 1) as f64).collect();
    let centre_k = (0..grid.len()).min_by(|&a, &b| grid[a].abs().total_cmp(&grid[b].abs())).unwrap_or(0);
    let mut scan: Vec<Option<(f64, Vec<PairFit>)>> = vec![None; grid.len()];
    let outwards = (centre_k..grid.len())
        .map(|k| (k, k.checked_sub(1).filter(|_| k > centre_k)))
        .chain((0..centre_k).rev().map(|k| (k, Some(k + 1))));
    for (k, inner) in outwards {
        let start = inner.and_then(|i| scan[i].as_ref()).map_or(&raw, |(_, fits)| fits);
        scan[k] = Some(robust_profile(&used, &model(grid[k]), tau, start));
        evaluations += 1;
    }
    let scan: Vec<(f64, Vec<PairFit>)> = scan.into_iter().flatten().collect();
    let best = (0..grid.len()).min_by(|&a, &b| scan[a].0.total_cmp(&scan[b].0)).unwrap_or(centre_k);
    let step = (hi - lo) / (opts.grid - 1) as f64;
    let bracket = |l: f64| ((l - step).max(lo), (l + step).min(hi));
    let mut best_fits = scan[best].1.clone();
    let mut coarse = golden(
        |l| {
            evaluations += 1;
            robust_profile(&used, &model(l), tau, &best_fits).0
        },
        bracket(grid[best]),
        10.0 * opts.tolerance,
    );
    // The inliers a pair keeps depend on the lambda whose RANSAC chose them, and pull the minimum
    // back towards it: from 0, random worlds with outliers gave 80-90 % of a strong distortion
    // (-0.218 as -0.194). So the search restarts from its own answer, each RANSAC on the points
    // undistorted by it, until the answer stays put.
    let settle = 10.0 * opts.tolerance;
    let mut restart = 0.0;
    for _ in 0..MAX_RESTARTS {
        if (coarse - restart).abs() <= settle {
            break;
        }
        restart = coarse;
        (best_fits, tau) = start_fits(&used, &model(restart), opts.inlier_px);
        coarse = golden(
            |l| {
                evaluations += 1;
                robust_profile(&used, &model(l), tau, &best_fits).0
            },
            bracket(restart),
            10.0 * opts.tolerance,
        );
    }
    // 2. Its inliers held, the smooth least-squares cost gives lambda and, by its curvature, the
    // standard deviation (a capped cost's jumps as matches enter and leave would pass for curvature).
    let (_, fits) = robust_profile(&used, &model(coarse), tau, &best_fits);
    let inliers: Vec<PairPixels> = used.iter().zip(&fits).map(|(pair, fit)| pick(pair, &fit.inliers)).collect();
    let starts: Vec<Option<Matrix3<f64>>> = fits.iter().map(|fit| fit.f).collect();
    evaluations += 1;
    let mut fixed = |lambda: f64| {
        evaluations += 1;
        inlier_profile(&inliers, &starts, &model(lambda))
    };
    let lambda = golden(|l| total(&fixed(l)).0, (coarse - 100.0 * opts.tolerance, coarse + 100.0 * opts.tolerance), opts.tolerance);
    let h = 50.0 * opts.tolerance;
    let stencil: Vec<Vec<(f64, usize)>> = (-2..=2).map(|k| fixed(lambda + k as f64 * h)).collect();
    let (c0, n) = total(&stencil[2]);
    let (c_pinhole, _) = total(&fixed(0.0));
    let dof = |n: usize, pairs: usize| n.saturating_sub(7 * pairs + 1).max(1) as f64;
    let joint = parabola(std::array::from_fn(|k| total(&stencil[k]).0), lambda, h, dof(n, inliers.len()));
    // Each pair's own minimum and variance from the same evaluations: the pairs of one lens must
    // agree on it. Their scatter about the joint lambda beyond their variances (the Birge ratio,
    // sqrt(chi^2 / (P - 1))) is what the joint curvature cannot see (a bias that differs by pair:
    // forward motion, few planes) and inflates the joint standard deviation.
    let own: Vec<(f64, f64)> = (0..inliers.len())
        .filter_map(|p| {
            let (_, np) = stencil[2][p];
            (np > 0).then(|| parabola(std::array::from_fn(|k| stencil[k][p].0), lambda, h, dof(np, 1))).flatten()
        })
        .collect();
    let pair_dispersion = if own.len() >= 2 {
        (own.iter().map(|(l, var)| (l - lambda).powi(2) / var).sum::<f64>() / (own.len() - 1) as f64).sqrt()
    } else {
        f64::NAN
    };
    // A search that had not settled when its restarts ran out (its last move beyond the settling
    // bracket) knows lambda no better than that move: on random worlds every such search but
    // one ended more than 0.01 off, at 3-10 of the curvature's standard deviations.
    let unsettled = if (coarse - restart).abs() > settle { (coarse - restart).abs() } else { 0.0 };
    let lambda_std = joint.map_or(f64::INFINITY, |(_, var)| (var.sqrt() * pair_dispersion.max(1.0)).hypot(unsettled));
    let rms = |c: f64| if n > 0 { (c / n as f64).sqrt() } else { f64::NAN };
    let inliers_pinhole = robust_profile(&used, &model(0.0), tau, &raw).1.iter().map(|fit| fit.inliers.iter().filter(|k| **k).count()).sum();
    Ok(DivisionEstimate {
        model: model(lambda),
        lambda_std,
        pair_dispersion,
        rms_px: rms(c0),
        rms_px_pinhole: rms(c_pinhole),
        inliers: n,
        inliers_pinhole,
        evaluations: evaluations + 1,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distort_inverts_undistort() {
        for lambda in [-0.4, -0.08, 0.0, 0.05, 0.2] {
            let m = Division::new(lambda, [760.0, 510.0], half_diagonal(1536.0, 1024.0)).unwrap();
            for p in [[0.0, 0.0], [1535.0, 1023.0], [760.0, 510.0], [100.0, 900.0]] {
                let back = m.undistort(m.distort(p).unwrap());
                assert!(
                    (back[0] - p[0]).abs() < 1e-9 && (back[1] - p[1]).abs() < 1e-9,
                    "{lambda} {p:?} {back:?}"
                );
            }
        }
    }

    #[test]
    fn a_pincushion_has_no_distorted_point_beyond_its_reach() {
        let m = Division::new(0.5, [0.0, 0.0], 100.0).unwrap();
        // rho_u^2 > 1 / (4 lambda) = 0.5: r_u > 70.7 px.
        assert!(m.distort([70.0, 0.0]).is_some());
        assert!(m.distort([71.0, 0.0]).is_none());
    }
}
