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
//! Fitzgibbon solves the same problem linearly (a quadratic eigenvalue problem of 9 points);
//! the profile is slower but uses every match, and its curvature gives `lambda`'s uncertainty.

use crate::error::{Error, Result};
use crate::fundamental::{optimal_fundamental, OptimalOptions};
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
    /// Sampson error (pixels) above which a match counts as an outlier; its cost is capped there.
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
    /// Standard deviation of `lambda` from the profile's curvature and the residuals' scale;
    /// infinite when the profile is flat (the pairs do not determine it).
    pub lambda_std: f64,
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

/// Each pair's matches undistorted by `model`.
fn undistorted(pair: &PairPixels, model: &Division) -> PairPixels {
    pair.0.iter().zip(&pair.1).map(|(p, q)| (model.undistort(*p), model.undistort(*q))).unzip()
}

fn sampson_errors(f: &Matrix3<f64>, (a, b): &PairPixels) -> Vec<f64> {
    a.iter()
        .zip(b)
        .map(|(p, q)| sampson(f, &Vector3::new(p[0], p[1], 1.0), &Vector3::new(q[0], q[1], 1.0)).map_or(f64::INFINITY, |s| s.error().abs()))
        .collect()
}

/// The maximum-likelihood F of matches, cut short: the profile needs its cost, not its last digits.
fn fitted(pair: &PairPixels) -> Option<Matrix3<f64>> {
    let opts = OptimalOptions { max_efns_iterations: 30, max_outer_iterations: 4 };
    optimal_fundamental(&pair.0, &pair.1, &opts).ok().map(|r| r.f)
}

/// The robust epipolar cost of the pairs undistorted by `lambda`: each pair's inliers found by a
/// seeded LO-RANSAC, its F fitted to them, the squared Sampson errors capped at `tau^2`.
/// Returns (cost, each pair's inliers as distorted matches).
fn robust_profile(pairs: &[PairPixels], model: &Division, tau: f64) -> (f64, Vec<PairPixels>) {
    let ransac = RansacOptions { threshold: tau, refine: false, ..Default::default() };
    let mut cost = 0.0;
    let mut kept = Vec::with_capacity(pairs.len());
    for pair in pairs {
        let u = undistorted(pair, model);
        let Ok(r) = find_fundamental(&u.0, &u.1, &ransac) else { continue };
        let pick = |p: &PairPixels| -> PairPixels {
            r.inliers.iter().zip(p.0.iter().zip(&p.1)).filter(|(k, _)| **k).map(|(_, (x, y))| (*x, *y)).unzip()
        };
        let Some(f) = fitted(&pick(&u)) else { continue };
        let errors = sampson_errors(&f, &u);
        cost += errors.iter().map(|e| e.min(tau).powi(2)).sum::<f64>();
        let inliers: PairPixels =
            errors.iter().zip(pair.0.iter().zip(&pair.1)).filter(|(e, _)| **e < tau).map(|(_, (x, y))| (*x, *y)).unzip();
        kept.push(inliers);
    }
    (cost, kept)
}

/// The epipolar cost of fixed inlier sets undistorted by `lambda`, each pair's F refitted:
/// smooth in `lambda` (no match enters or leaves). Returns (sum of squared Sampson errors, matches).
fn inlier_profile(inliers: &[PairPixels], model: &Division) -> (f64, usize) {
    let (mut cost, mut n) = (0.0, 0);
    for pair in inliers {
        let u = undistorted(pair, model);
        if u.0.len() < 8 {
            continue;
        }
        let Some(f) = fitted(&u) else { continue };
        cost += sampson_errors(&f, &u).iter().map(|e| e * e).sum::<f64>();
        n += u.0.len();
    }
    (cost, n)
}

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
/// minimises their robust epipolar cost with every F refitted (the profile of the F's).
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
    let tau = opts.inlier_px;
    let model = |lambda: f64| Division { lambda, centre, scale };
    let mut evaluations = 0;
    // 1. Where the robust cost is least: a grid, then a golden section between the best's neighbours.
    let step = (hi - lo) / (opts.grid - 1) as f64;
    let mut robust = |lambda: f64| {
        evaluations += 1;
        robust_profile(&used, &model(lambda), tau).0
    };
    let scan: Vec<(f64, f64)> = (0..opts.grid).map(|k| lo + step * k as f64).map(|l| (l, robust(l))).collect();
    let best = scan.iter().min_by(|x, y| x.1.total_cmp(&y.1)).map_or(0.0, |b| b.0);
    let coarse = golden(&mut robust, ((best - step).max(lo), (best + step).min(hi)), 10.0 * opts.tolerance);
    // 2. Its inliers held, the smooth least-squares cost gives lambda and, by its curvature, the
    // standard deviation (a capped cost's jumps as matches enter and leave would pass for curvature).
    let (_, inliers) = robust_profile(&used, &model(coarse), tau);
    evaluations += 1;
    let mut fixed = |lambda: f64| {
        evaluations += 1;
        inlier_profile(&inliers, &model(lambda))
    };
    let lambda = golden(|l| fixed(l).0, (coarse - 100.0 * opts.tolerance, coarse + 100.0 * opts.tolerance), opts.tolerance);
    let (c0, n) = fixed(lambda);
    // A least-squares parabola through five points: for abscissae -2..2 its quadratic
    // coefficient is sum (k^2 - 2) c_k / 14.
    let h = 50.0 * opts.tolerance;
    let quadratic = [-2.0f64, -1.0, 1.0, 2.0].iter().map(|&k| (k * k - 2.0) * fixed(lambda + k * h).0).sum::<f64>() - 2.0 * c0;
    let curvature = 2.0 * quadratic / 14.0 / (h * h);
    let (c_pinhole, _) = fixed(0.0);
    let dof = n.saturating_sub(7 * inliers.len() + 1).max(1) as f64;
    // Near the minimum, sum e^2 ~ c0 + J^T J (l - l0)^2, J^T J = curvature / 2: var = sigma^2 / J^T J.
    let lambda_std = if curvature > 0.0 { (2.0 * (c0 / dof) / curvature).sqrt() } else { f64::INFINITY };
    let rms = |c: f64| if n > 0 { (c / n as f64).sqrt() } else { f64::NAN };
    let inliers_pinhole = robust_profile(&used, &model(0.0), tau).1.iter().map(|p| p.0.len()).sum();
    Ok(DivisionEstimate {
        model: model(lambda),
        lambda_std,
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
