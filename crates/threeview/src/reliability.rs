//! Degeneracy diagnostics of a three-view result and the plain-word reasons not to trust it.
//!
//! Every threshold below is documented with its reason in `docs/reliability.md`. A result is
//! [`reliable`](crate::ThreeViewCameras::reliable) when none of the [`Warning`]s applies.

use crate::focal::FocalSolution;
use crate::geometry::{angle_between, rotation_angle, smallest_symmetric_eigenpair};
use crate::motion::Motion;
use crate::sampson::sampson;
use crate::views::{Camera, PairMatches, PAIRS};
use nalgebra::{Matrix3, SMatrix, Vector3};
use std::fmt;

/// Hessian condition of Eq. (5) above which the focal lengths are poorly determined: random
/// generic scenes with 1 px noise give 3e2 (median) to 1.2e4 (max of 300), exact simultaneous
/// fixation > 1e8, noisy pure translation 3e3-1e7 (median 1e5).
pub const FOCAL_CONDITION_WARNING: f64 = 1e5;

/// Smallest angle (degrees) of the triangle of centres below which the baseline ratio is
/// poorly determined (undetermined for collinear centres).
pub const COLLINEAR_ANGLE_WARNING_DEG: f64 = 5.0;

/// `|det[a_i, a_j, b]|` (unit optical axes, unit baseline) below which a pair counts as
/// fixating: its optical axes (nearly) meet or are parallel, `(k, F k) ~ 0`. Descriptive
/// only: the three-view solution handles fixating pairs, and for simultaneous fixation the
/// Hessian condition is the measure (with noise the estimated axes of simultaneously
/// fixating cameras reach 0.015, those of generic scenes go down to 0.005).
pub const FIXATION_COPLANARITY: f64 = 0.01;

/// Largest pairwise rotation (degrees) below which the cameras count as purely translated:
/// noise makes the estimated rotations of a pure translation up to ~6 deg (1 px), the largest
/// pairwise rotation of random generic scenes is at least 10 deg.
pub const PURE_TRANSLATION_DEG: f64 = 5.0;

/// A pair shows no parallax when a homography explains its matches to within this many times
/// the epipolar (Sampson) residual of F: the pure-noise ratio is about 2 (transfer error in
/// two coordinates against one epipolar distance), generic scenes give 10-1000.
pub const PARALLAX_RATIO: f64 = 3.0;

/// RMS epipolar distance, in units of f0, above which a pair's matches are not explained by
/// its F (1 % of the image size: ~10 px, far above matching noise).
pub const MISMATCH_RMS: f64 = 0.01;

/// Residual floor in units of f0, so that exact data (both residuals ~1e-12 px) are judged by
/// the homography residual alone.
const RESIDUAL_FLOOR: f64 = 1e-9;

/// Everything a caller needs to judge the result (thresholds below).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Diagnostics {
    pub f0: f64,
    /// The focal-length minimum and its Hessian (conditioning of the focal problem).
    pub focal: FocalSolution,
    /// The motion alternation: iterations, convergence, G's eigenvalues, sign margins.
    pub motion: Motion,
    /// Smallest angle (degrees) of the triangle of the camera centres: near 0 the centres are
    /// nearly collinear and |t2|/|t1| is poorly determined by the fundamental matrices.
    pub min_centre_angle_deg: f64,
    /// Fixation, rotation and parallax of the pairs (0,1), (0,2), (1,2).
    pub pairs: [PairDiagnostics; 3],
}

/// Diagnostics of one pair (i, j) of the result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairDiagnostics {
    /// `|det[a_i, a_j, b]|` of the unit optical axes and the unit baseline: 0 when the axes
    /// meet or are parallel (fixating pair, paper Fig. 1), about 0.1-0.5 for generic pairs.
    pub axis_coplanarity: f64,
    /// `| |P - C_i| - |P - C_j| | / |C_i - C_j|` with P the point where the axes pass closest
    /// (0 for parallel axes): 0 with a fixating pair is the isosceles configuration of the
    /// paper's Fig. 5, in which equal focal lengths are not determined by this pair.
    pub isosceles_asymmetry: f64,
    /// Angle (degrees) of the relative rotation of the pair.
    pub rotation_deg: f64,
    /// RMS transfer error (pixels in image j) of the best homography through the pair's
    /// matches; `None` when the matches do not determine one.
    pub homography_rms_px: Option<f64>,
    /// RMS Sampson distance (pixels) of the pair's matches to its fundamental matrix.
    pub epipolar_rms_px: f64,
}

impl PairDiagnostics {
    pub fn fixating(&self) -> bool {
        self.axis_coplanarity < FIXATION_COPLANARITY
    }

    /// A homography explains the matches about as well as F (pure rotation, or a planar scene).
    pub fn no_parallax(&self, f0: f64) -> bool {
        self.homography_rms_px.is_some_and(|h| h < PARALLAX_RATIO * self.epipolar_rms_px + RESIDUAL_FLOOR * f0)
    }
}

/// One reason not to trust a three-view result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Warning {
    /// The Hessian of Eq. (5) is ill-conditioned or singular (`condition` may be infinite).
    FocalIllConditioned { condition: f64, weakest_camera: usize },
    /// No rotation between any two cameras: parallel optical axes (fixation at infinity).
    PureTranslation { max_rotation_deg: f64 },
    /// A homography explains the pair's matches: no parallax, so neither F nor the focal
    /// lengths are determined by them (pure rotation, all centres equal, or a planar scene).
    NoParallax { pair: (usize, usize), homography_rms_px: f64, epipolar_rms_px: f64 },
    /// The pair's matches do not satisfy its F (they are not its inliers, or F is wrong).
    FundamentalMismatch { pair: (usize, usize), epipolar_rms_px: f64 },
    /// The camera centres are nearly collinear.
    CollinearCentres { min_angle_deg: f64 },
    /// G's eigenvector contradicted a baseline sign fixed by the pair's matches.
    BaselineConflict,
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Warning::FocalIllConditioned { condition, weakest_camera } => write!(
                f,
                "focal lengths poorly determined: Hessian of Eq. (5) has condition {condition:.3e} \
                 (weakest camera {weakest_camera}); near-simultaneous fixation"
            ),
            Warning::PureTranslation { max_rotation_deg } => write!(
                f,
                "no rotation between the cameras (at most {max_rotation_deg:.3} deg, pure translation): \
                 parallel optical axes fixate a point at infinity, the focal lengths are not determined"
            ),
            Warning::NoParallax { pair, homography_rms_px, epipolar_rms_px } => write!(
                f,
                "pair ({}, {}) shows no parallax: a homography explains its matches to {homography_rms_px:.3} px \
                 (F: {epipolar_rms_px:.3} px); pure rotation or a planar scene, F and the focal lengths are \
                 not determined",
                pair.0, pair.1
            ),
            Warning::FundamentalMismatch { pair, epipolar_rms_px } => write!(
                f,
                "the matches of pair ({}, {}) do not fit its fundamental matrix ({epipolar_rms_px:.3} px RMS \
                 from their epipolar lines): the sign tests and diagnostics of that pair are meaningless",
                pair.0, pair.1
            ),
            Warning::CollinearCentres { min_angle_deg } => write!(
                f,
                "camera centres nearly collinear (smallest triangle angle {min_angle_deg:.2} deg): \
                 the ratio of the baselines is poorly determined by fundamental matrices"
            ),
            Warning::BaselineConflict => {
                write!(f, "the translation eigenvector of G contradicted a pairwise baseline sign during the iterations")
            }
        }
    }
}

/// Optical axis (unit, world frame) of a `cam_from_world` camera: the third row of R.
fn axis(c: &Camera) -> Vector3<f64> {
    c.rotation.row(2).transpose()
}

/// Diagnostics of the pair of cameras i, j from its matches and F (pixels, `x_j^T F x_i = 0`).
pub fn pair_diagnostics(ci: &Camera, cj: &Camera, f: &Matrix3<f64>, m: &PairMatches<'_>) -> PairDiagnostics {
    let (ai, aj) = (axis(ci), axis(cj));
    let b = cj.centre() - ci.centre();
    let bn = b.norm();
    let axis_coplanarity = if bn > 0.0 { ai.cross(&aj).dot(&b).abs() / bn } else { 0.0 };
    // Closest points C_i + s a_i, C_j + u a_j of the two axes.
    let (d, e) = (ai.dot(&aj), ai.dot(&b));
    let g = aj.dot(&b);
    let den = 1.0 - d * d;
    let isosceles_asymmetry = if den > 1e-12 && bn > 0.0 {
        let s = (e - d * g) / den;
        let u = (d * e - g) / den;
        let p = (ci.centre() + ai * s + cj.centre() + aj * u) * 0.5;
        ((p - ci.centre()).norm() - (p - cj.centre()).norm()).abs() / bn
    } else {
        0.0
    };
    let rotation_deg = rotation_angle(&(cj.rotation * ci.rotation.transpose())).to_degrees();
    PairDiagnostics {
        axis_coplanarity,
        isosceles_asymmetry,
        rotation_deg,
        homography_rms_px: homography_rms(m.points_i, m.points_j),
        epipolar_rms_px: sampson_rms(f, m.points_i, m.points_j),
    }
}

/// Reasons not to trust a result, from its diagnostics. With `focal_known` (the caller gave the
/// focal lengths) the two warnings about determining them do not apply.
pub fn warnings(d: &Diagnostics, focal_known: bool) -> Vec<Warning> {
    let mut out = Vec::new();
    let focal = &d.focal;
    if !focal_known && !(focal.condition < FOCAL_CONDITION_WARNING) {
        out.push(Warning::FocalIllConditioned { condition: focal.condition, weakest_camera: focal.weakest_camera });
    }
    let max_rotation_deg = d.pairs.iter().map(|p| p.rotation_deg).fold(0.0, f64::max);
    if !focal_known && max_rotation_deg < PURE_TRANSLATION_DEG {
        out.push(Warning::PureTranslation { max_rotation_deg });
    }
    for (p, &pair) in d.pairs.iter().zip(PAIRS.iter()) {
        if p.epipolar_rms_px > MISMATCH_RMS * d.f0 {
            out.push(Warning::FundamentalMismatch { pair, epipolar_rms_px: p.epipolar_rms_px });
        } else if let (true, Some(h)) = (p.no_parallax(d.f0), p.homography_rms_px) {
            out.push(Warning::NoParallax { pair, homography_rms_px: h, epipolar_rms_px: p.epipolar_rms_px });
        }
    }
    if d.min_centre_angle_deg < COLLINEAR_ANGLE_WARNING_DEG {
        out.push(Warning::CollinearCentres { min_angle_deg: d.min_centre_angle_deg });
    }
    if d.motion.baseline_conflict {
        out.push(Warning::BaselineConflict);
    }
    out
}

/// RMS Sampson distance (pixels) of matches to an OpenCV-convention F (`x_j^T F x_i = 0`).
fn sampson_rms(f: &Matrix3<f64>, pi: &[[f64; 2]], pj: &[[f64; 2]]) -> f64 {
    let f = f / f.norm();
    let (mut s, mut n) = (0.0, 0usize);
    for (a, b) in pi.iter().zip(pj) {
        // Matches where the error is undefined (at the epipoles) or overflows are left out.
        let d2 = sampson(&f, &Vector3::new(a[0], a[1], 1.0), &Vector3::new(b[0], b[1], 1.0)).map(|s| s.squared());
        if let Some(d2) = d2.filter(|d2| d2.is_finite()) {
            s += d2;
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt()
    }
}

/// Hartley normalisation of a point set (centroid 0, RMS distance sqrt 2), `None` if degenerate.
fn normaliser(p: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    let n = p.len() as f64;
    let (cx, cy) = p.iter().fold((0.0, 0.0), |(a, b), q| (a + q[0] / n, b + q[1] / n));
    let ms = p.iter().map(|q| (q[0] - cx).powi(2) + (q[1] - cy).powi(2)).sum::<f64>() / n;
    let s = (2.0 / ms).sqrt();
    (s.is_finite() && s > 0.0).then(|| Matrix3::new(s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0))
}

/// RMS transfer error (pixels, image j) of the normalised-DLT homography through the matches,
/// `None` for fewer than 5 matches (4 always fit exactly) or when the fit is degenerate.
pub(crate) fn homography_rms(pi: &[[f64; 2]], pj: &[[f64; 2]]) -> Option<f64> {
    if pi.len() < 5 || pi.len() != pj.len() {
        return None;
    }
    let (ti, tj) = (normaliser(pi)?, normaliser(pj)?);
    let h = tj.try_inverse()? * dlt_homography(&DltNormal::accumulate(pi, pj, &ti, &tj))? * ti;
    let (mut s, mut n) = (0.0, 0.0);
    for (a, b) in pi.iter().zip(pj) {
        let p = h * Vector3::new(a[0], a[1], 1.0);
        if !(p.z * p.z > 1e-24 * p.norm_squared()) {
            return None; // a match mapped to infinity: no homography fits
        }
        s += (p.x / p.z - b[0]).powi(2) + (p.y / p.z - b[1]).powi(2);
        n += 1.0;
    }
    let rms = (s / n).sqrt();
    rms.is_finite().then_some(rms)
}

/// The 9x9 normal matrix `M = sum r r^T` of the DLT rows `r` of `y x (H x) = 0` (h row-major),
/// kept as its four distinct 3x3 blocks: with `X = x x^T` summed over the (normalised) matches,
/// `M = [[S, 0, -Sx], [0, S, -Sy], [-Sx, -Sy, Sr]]` for `S = sum X`, `Sx = sum y1 X`,
/// `Sy = sum y2 X`, `Sr = sum (y1^2 + y2^2) X`. Accumulating 4 x 6 numbers per match instead of
/// two 9x9 outer products is what makes the parallax test cheap (issue 20).
pub(crate) struct DltNormal {
    s: Matrix3<f64>,
    sx: Matrix3<f64>,
    sy: Matrix3<f64>,
    sr: Matrix3<f64>,
}

impl DltNormal {
    fn accumulate(pi: &[[f64; 2]], pj: &[[f64; 2]], ti: &Matrix3<f64>, tj: &Matrix3<f64>) -> Self {
        // X = x x^T has six distinct entries (x.z = 1: both normalisers are affine); the four
        // sums of them weighted by 1, y1, y2, y1^2 + y2^2 are all that the blocks need.
        let mut sums = [[0.0f64; 6]; 4];
        for (a, b) in pi.iter().zip(pj) {
            let (x0, x1) = (ti[(0, 0)] * a[0] + ti[(0, 2)], ti[(1, 1)] * a[1] + ti[(1, 2)]);
            let (y1, y2) = (tj[(0, 0)] * b[0] + tj[(0, 2)], tj[(1, 1)] * b[1] + tj[(1, 2)]);
            let monomials = [x0 * x0, x0 * x1, x0, x1 * x1, x1, 1.0];
            for (sum, w) in sums.iter_mut().zip([1.0, y1, y2, y1 * y1 + y2 * y2]) {
                for (s, m) in sum.iter_mut().zip(monomials) {
                    *s += w * m;
                }
            }
        }
        let block = |m: &[f64; 6]| Matrix3::new(m[0], m[1], m[2], m[1], m[3], m[4], m[2], m[4], m[5]);
        DltNormal { s: block(&sums[0]), sx: block(&sums[1]), sy: block(&sums[2]), sr: block(&sums[3]) }
    }

    fn full(&self) -> SMatrix<f64, 9, 9> {
        let mut m = SMatrix::<f64, 9, 9>::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.s);
        m.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.s);
        m.fixed_view_mut::<3, 3>(6, 6).copy_from(&self.sr);
        m.fixed_view_mut::<3, 3>(0, 6).copy_from(&-self.sx);
        m.fixed_view_mut::<3, 3>(6, 0).copy_from(&-self.sx);
        m.fixed_view_mut::<3, 3>(3, 6).copy_from(&-self.sy);
        m.fixed_view_mut::<3, 3>(6, 3).copy_from(&-self.sy);
        m
    }
}

/// The unit eigenvector of the smallest eigenvalue of the DLT normal matrix, as H.
///
/// An eigenpair (lambda, h) with `lambda < lambda_min(S)` has `h1 = (S - lambda)^-1 Sx h3`,
/// `h2 = (S - lambda)^-1 Sy h3` and `C(lambda) h3 = lambda h3` with the Schur complement
/// `C(lambda) = Sr - Sx (S - lambda)^-1 Sx - Sy (S - lambda)^-1 Sy`; the smallest eigenvalue
/// of M lies there (interlacing with its block S). So lambda solves `nu(lambda) = lambda`, nu
/// the smallest eigenvalue of C, with `nu' = -(|h1|^2 + |h2|^2)` for unit h3: Newton from 0
/// converges in 2-3 steps (lambda is the algebraic residual, far below lambda_min(S)). Same
/// vector as the 9x9 eigendecomposition to rounding, which stays as the fallback.
pub(crate) fn dlt_homography(m: &DltNormal) -> Option<Matrix3<f64>> {
    let scale = m.s.trace() + m.sr.trace();
    if !(scale.is_finite() && scale > 0.0) {
        return None;
    }
    let mut lambda = 0.0;
    for _ in 0..8 {
        let Some(ch) = (m.s - Matrix3::identity() * lambda).cholesky() else { break };
        let (u, v) = (ch.solve(&m.sx), ch.solve(&m.sy));
        let c = m.sr - m.sx * u - m.sy * v;
        let Some((h3, nu)) = smallest_symmetric_eigenpair(&(0.5 * (c + c.transpose()))) else { break };
        let (h1, h2) = (u * h3, v * h3);
        let step = (nu - lambda) / (1.0 + h1.norm_squared() + h2.norm_squared());
        lambda += step;
        if !lambda.is_finite() {
            break;
        }
        if step.abs() <= 1e-13 * scale {
            let n = (h1.norm_squared() + h2.norm_squared() + 1.0).sqrt();
            return Some(Matrix3::from_rows(&[h1.transpose() / n, h2.transpose() / n, h3.transpose() / n]));
        }
    }
    let full = m.full();
    if !full.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = full.symmetric_eigen();
    let v = eig.eigenvectors.column(eig.eigenvalues.imin());
    Some(Matrix3::from_fn(|r, c| v[3 * r + c]))
}

/// Smallest interior angle (radians) of the triangle of three points (0 if a side vanishes).
pub fn min_triangle_angle(c: &[Vector3<f64>; 3]) -> f64 {
    [(0, 1, 2), (1, 2, 0), (2, 0, 1)]
        .iter()
        .map(|&(a, b, d)| angle_between(&(c[b] - c[a]), &(c[d] - c[a])))
        .fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// The DLT as written in textbooks: two 9-vectors per match, the 9x9 eigendecomposition.
    fn reference_dlt(pi: &[[f64; 2]], pj: &[[f64; 2]], ti: &Matrix3<f64>, tj: &Matrix3<f64>) -> Matrix3<f64> {
        let mut ata = SMatrix::<f64, 9, 9>::zeros();
        for (a, b) in pi.iter().zip(pj) {
            let x = ti * Vector3::new(a[0], a[1], 1.0);
            let y = tj * Vector3::new(b[0], b[1], 1.0);
            let r1 = SMatrix::<f64, 9, 1>::from_column_slice(&[0.0, 0.0, 0.0, -x.x, -x.y, -x.z, y.y * x.x, y.y * x.y, y.y * x.z]);
            let r2 = SMatrix::<f64, 9, 1>::from_column_slice(&[x.x, x.y, x.z, 0.0, 0.0, 0.0, -y.x * x.x, -y.x * x.y, -y.x * x.z]);
            ata += r1 * r1.transpose() + r2 * r2.transpose();
        }
        let eig = ata.symmetric_eigen();
        let v = eig.eigenvectors.column(eig.eigenvalues.imin());
        Matrix3::from_fn(|r, c| v[3 * r + c])
    }

    /// Matches of a random homography plus `parallax` px of a random displacement (0: exact).
    fn matches(r: &mut StdRng, n: usize, parallax: f64) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
        let h = Matrix3::new(1.0, 0.1, 20.0, -0.05, 0.9, 5.0, 1e-4, -2e-4, 1.0) + Matrix3::from_fn(|_, _| r.random_range(-1e-5..1e-5));
        let pi: Vec<[f64; 2]> = (0..n).map(|_| [r.random_range(0.0..1024.0), r.random_range(0.0..768.0)]).collect();
        let pj = pi
            .iter()
            .map(|a| {
                let p = h * Vector3::new(a[0], a[1], 1.0);
                [p.x / p.z + parallax * r.random_range(-1.0..1.0), p.y / p.z + parallax * r.random_range(-1.0..1.0)]
            })
            .collect();
        (pi, pj)
    }

    #[test]
    fn structured_dlt_is_the_nine_by_nine_eigenvector() {
        let mut r = StdRng::seed_from_u64(7);
        let mut worst: f64 = 0.0;
        for trial in 0..300 {
            let parallax = [0.0, 0.3, 3.0, 30.0, 300.0][trial % 5];
            let (pi, pj) = matches(&mut r, 8 + trial % 200, parallax);
            let (ti, tj) = (normaliser(&pi).unwrap(), normaliser(&pj).unwrap());
            let fast = dlt_homography(&DltNormal::accumulate(&pi, &pj, &ti, &tj)).unwrap();
            let slow = reference_dlt(&pi, &pj, &ti, &tj);
            let sign = if fast.dot(&slow) < 0.0 { -1.0 } else { 1.0 };
            worst = worst.max((fast - sign * slow).norm());
        }
        assert!(worst < 1e-9, "largest difference of the unit homographies: {worst:e}");
    }

    #[test]
    fn exact_homography_has_zero_transfer_error() {
        let mut r = StdRng::seed_from_u64(8);
        let (pi, pj) = matches(&mut r, 50, 0.0);
        assert!(homography_rms(&pi, &pj).unwrap() < 1e-8);
        let (pi, pj) = matches(&mut r, 50, 3.0);
        let rms = homography_rms(&pi, &pj).unwrap();
        assert!(rms > 1.0 && rms < 3.0, "{rms}");
    }
}
