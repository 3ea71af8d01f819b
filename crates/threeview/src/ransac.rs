//! Robust fundamental-matrix estimation: LO-RANSAC with the 7-point minimal solver, MSAC
//! scoring on the Sampson error, adaptive stopping, DEGENSAC's test for samples dominated by a
//! plane, an optional "real focal" check, and the optimal (EFNS, maximum-likelihood) F on the
//! final inliers.
//!
//! References: O. Chum, J. Matas, J. Kittler, "Locally optimized RANSAC", DAGM 2003 (LO);
//! P. Torr, A. Zisserman, "MLESAC", CVIU 2000 (MSAC scoring); O. Chum, T. Werner, J. Matas,
//! "Two-view geometry estimation unaffected by a dominant plane", CVPR 2005 (DEGENSAC: a
//! sample with five or more points on one homography compatible with F is degenerate);
//! Y. Kocur, D. Kyselica, Z. Kukelova, "Robust self-calibration of focal lengths from the
//! fundamental matrix", CVPR 2024 (rejecting hypotheses whose Bougnoux focal lengths are
//! imaginary).
//!
//! When does it fail: fewer than 8 inliers, all points on one plane (F is then not determined:
//! every sample is degenerate and the estimator reports it), or an inlier ratio so low that the
//! iteration bound is reached before an all-inlier sample is drawn.

use crate::error::{Error, Result};
use crate::focal::real_cubic_roots;
use crate::fundamental::{eight_point, optimal_fundamental, OptimalOptions};
use crate::sampson::sampson;
use nalgebra::{Matrix3, SMatrix, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Options of [`find_fundamental`]; defaults follow `cv2.findFundamentalMat`'s.
#[derive(Debug, Clone, Copy)]
pub struct RansacOptions {
    /// Inlier threshold on the Sampson distance, pixels.
    pub threshold: f64,
    /// Probability of having drawn one all-inlier sample when stopping.
    pub confidence: f64,
    pub max_iterations: usize,
    pub seed: u64,
    /// Reject hypotheses with imaginary two-view focal lengths (needs the principal points).
    pub real_focal_check: Option<RealFocalCheck>,
    /// Refine the final F by the maximum-likelihood EFNS estimate on the inliers.
    pub refine: bool,
}

/// Principal points and scale for the real-focal check.
#[derive(Debug, Clone, Copy)]
pub struct RealFocalCheck {
    pub principal_points: [Vector2<f64>; 2],
    pub f0: f64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        RansacOptions { threshold: 1.0, confidence: 0.999, max_iterations: 10_000, seed: 0, real_focal_check: None, refine: true }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct RansacResult {
    /// `x_j^T F x_i = 0`, unit norm, rank 2.
    pub f: Matrix3<f64>,
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
    /// Mean Sampson distance of the inliers, pixels.
    pub mean_sampson_px: f64,
    pub iterations: usize,
    /// Samples rejected as degenerate (collinear or plane-dominated).
    pub degenerate_samples: usize,
    /// Hypotheses rejected by the real-focal check.
    pub imaginary_rejected: usize,
    /// Local optimisations run.
    pub local_optimisations: usize,
    /// Whether the EFNS refinement converged (false if not run).
    pub refined: bool,
}

/// Squared Sampson distance of a match to F (pixels^2), infinite where it is undefined: such
/// a match is never an inlier and scores the truncation.
fn sampson_sq(f: &Matrix3<f64>, a: &[f64; 2], b: &[f64; 2]) -> f64 {
    sampson(f, &Vector3::new(a[0], a[1], 1.0), &Vector3::new(b[0], b[1], 1.0)).map_or(f64::INFINITY, |s| s.squared())
}

/// The 7-point solver: up to three F with `x_j^T F x_i = 0` through seven matches (already
/// normalised), from the two-dimensional null space and the cubic det(a F1 + (1-a) F2) = 0.
fn seven_point(xi: &[Vector3<f64>; 7], xj: &[Vector3<f64>; 7]) -> Vec<Matrix3<f64>> {
    let mut a = SMatrix::<f64, 7, 9>::zeros();
    for r in 0..7 {
        for k in 0..9 {
            a[(r, k)] = xj[r][k / 3] * xi[r][k % 3];
        }
    }
    // Null space by Gaussian elimination with full pivoting on the 7x9 system.
    let mut cols: [usize; 9] = std::array::from_fn(|k| k);
    for r in 0..7 {
        let (mut br, mut bc, mut bv) = (r, r, 0.0);
        for i in r..7 {
            for j in r..9 {
                let v = a[(i, j)].abs();
                if v > bv {
                    (br, bc, bv) = (i, j, v);
                }
            }
        }
        if bv < 1e-12 {
            return vec![];
        }
        a.swap_rows(r, br);
        a.swap_columns(r, bc);
        cols.swap(r, bc);
        let p = a[(r, r)];
        for j in r..9 {
            a[(r, j)] /= p;
        }
        for i in 0..7 {
            if i != r {
                let m = a[(i, r)];
                if m != 0.0 {
                    for j in r..9 {
                        a[(i, j)] -= m * a[(r, j)];
                    }
                }
            }
        }
    }
    // Free variables are the permuted columns 7 and 8.
    let basis = |free: usize| -> Matrix3<f64> {
        let mut v = [0.0; 9];
        v[cols[free]] = 1.0;
        for r in 0..7 {
            v[cols[r]] = -a[(r, free)];
        }
        Matrix3::from_fn(|r, c| v[3 * r + c])
    };
    let (f1, f2) = (basis(7), basis(8));
    // det(a F1 + (1 - a) F2) is a cubic in a: interpolate it from four values.
    let det = |t: f64| (f1 * t + f2 * (1.0 - t)).determinant();
    let (d0, d1, dm, d2) = (det(0.0), det(1.0), det(-1.0), det(2.0));
    let c0 = d0;
    let c2 = (d1 + dm) / 2.0 - d0;
    let odd = (d1 - dm) / 2.0; // c1 + c3
    let c3 = (d2 - c0 - 4.0 * c2 - 2.0 * odd) / 6.0;
    let c1 = odd - c3;
    real_cubic_roots(&[c0, c1, c2, c3]).into_iter().map(|t| f1 * t + f2 * (1.0 - t)).collect()
}

/// Similarity to centroid 0 and mean distance sqrt(2) (Hartley), as a matrix.
fn normaliser(p: &[[f64; 2]]) -> Matrix3<f64> {
    let n = p.len() as f64;
    let (cx, cy) = p.iter().fold((0.0, 0.0), |(a, b), q| (a + q[0] / n, b + q[1] / n));
    let d = p.iter().map(|q| ((q[0] - cx).powi(2) + (q[1] - cy).powi(2)).sqrt()).sum::<f64>() / n;
    let s = if d > 0.0 { std::f64::consts::SQRT_2 / d } else { 1.0 };
    Matrix3::new(s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0)
}

/// Twice the area of the triangle of three points.
fn area2(a: &Vector3<f64>, b: &Vector3<f64>, c: &Vector3<f64>) -> f64 {
    ((b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x)).abs()
}

/// A sample is unusable when three of its points are nearly collinear in either image.
fn collinear_sample(xi: &[Vector3<f64>; 7], xj: &[Vector3<f64>; 7]) -> bool {
    for a in 0..7 {
        for b in a + 1..7 {
            for c in b + 1..7 {
                if area2(&xi[a], &xi[b], &xi[c]) < 1e-6 || area2(&xj[a], &xj[b], &xj[c]) < 1e-6 {
                    return true;
                }
            }
        }
    }
    false
}

/// DEGENSAC's test: F is plane-degenerate when five of the seven sample points satisfy one
/// homography compatible with F, `H = [e']x F - e' (M^-1 b)^T` built from three of them.
fn plane_degenerate(f: &Matrix3<f64>, xi: &[Vector3<f64>; 7], xj: &[Vector3<f64>; 7], tol2: f64) -> bool {
    let (e2, _) = crate::geometry::smallest_eigenvector(&(f * f.transpose())); // F^T e' = 0
    let a = crate::geometry::cross_matrix(&e2) * f;
    const TRIPLETS: [[usize; 3]; 5] = [[0, 1, 2], [3, 4, 5], [0, 1, 6], [3, 4, 6], [2, 5, 6]];
    for t in TRIPLETS {
        let m = Matrix3::from_rows(&[xi[t[0]].transpose(), xi[t[1]].transpose(), xi[t[2]].transpose()]);
        let b = Vector3::from_fn(|k, _| {
            let (x, y) = (&xi[t[k]], &xj[t[k]]);
            let ax = a * x;
            let c = y.cross(&ax);
            let d = y.cross(&e2);
            c.dot(&d) / d.norm_squared().max(1e-300)
        });
        let Some(minv) = m.try_inverse() else { continue };
        let h = a - e2 * (minv * b).transpose();
        let on_plane = (0..7)
            .filter(|&k| {
                let p = h * xi[k];
                if p.z.abs() < 1e-12 {
                    return false;
                }
                let q = xj[k] / xj[k].z;
                let d = (p.x / p.z - q.x).powi(2) + (p.y / p.z - q.y).powi(2);
                d < tol2
            })
            .count();
        if on_plane >= 5 {
            return true;
        }
    }
    false
}

/// Both Bougnoux focal lengths real for `f` (pixels, OpenCV convention)?
fn real_focals(f: &Matrix3<f64>, check: &RealFocalCheck) -> bool {
    let pp = check.principal_points;
    match crate::frame::paper_fundamental(f, &pp[0], &pp[1], check.f0, "F") {
        Ok(fp) => matches!(crate::twoview::bougnoux_x(&fp), Ok((x, y)) if x > -1.0 && y > -1.0),
        Err(_) => false,
    }
}

/// MSAC score (sum of truncated squared Sampson distances) and inlier count.
fn score(f: &Matrix3<f64>, a: &[[f64; 2]], b: &[[f64; 2]], t2: f64) -> (f64, usize) {
    let (mut s, mut n) = (0.0, 0usize);
    for (p, q) in a.iter().zip(b) {
        let e = sampson_sq(f, p, q);
        if e < t2 {
            s += e;
            n += 1;
        } else {
            s += t2;
        }
    }
    (s, n)
}

fn inlier_subset(f: &Matrix3<f64>, a: &[[f64; 2]], b: &[[f64; 2]], t2: f64) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    a.iter().zip(b).filter(|(p, q)| sampson_sq(f, p, q) < t2).map(|(p, q)| (*p, *q)).unzip()
}

/// Local optimisation: iterated least squares (8-point) on the inliers with the threshold.
fn local_optimise(f: &Matrix3<f64>, a: &[[f64; 2]], b: &[[f64; 2]], t2: f64) -> Matrix3<f64> {
    let mut best = *f;
    let mut best_score = score(f, a, b, t2).0;
    for _ in 0..4 {
        let (ia, ib) = inlier_subset(&best, a, b, t2);
        let Ok(g) = eight_point(&ia, &ib) else { break };
        let s = score(&g, a, b, t2).0;
        if s < best_score {
            best = g;
            best_score = s;
        } else {
            break;
        }
    }
    best
}

/// Robust F of matches with outliers (`points_i[k]` in image i matches `points_j[k]`).
pub fn find_fundamental(points_i: &[[f64; 2]], points_j: &[[f64; 2]], opts: &RansacOptions) -> Result<RansacResult> {
    let n = points_i.len();
    if points_j.len() != n {
        return Err(Error::invalid("points", format!("{n} points in image i, {} in image j", points_j.len())));
    }
    if n < 8 {
        return Err(Error::TooFewMatches { pair: (0, 1), got: n, needed: 8 });
    }
    crate::frame::check_points(points_i, "points_i")?;
    crate::frame::check_points(points_j, "points_j")?;
    if !(opts.threshold > 0.0 && opts.threshold.is_finite()) {
        return Err(Error::invalid("threshold", format!("{} is not a positive number", opts.threshold)));
    }
    if !(opts.confidence > 0.0 && opts.confidence < 1.0) {
        return Err(Error::invalid("confidence", format!("{} is not in (0, 1)", opts.confidence)));
    }
    let (ti, tj) = (normaliser(points_i), normaliser(points_j));
    let xi: Vec<Vector3<f64>> = points_i.iter().map(|p| ti * Vector3::new(p[0], p[1], 1.0)).collect();
    let xj: Vec<Vector3<f64>> = points_j.iter().map(|p| tj * Vector3::new(p[0], p[1], 1.0)).collect();
    let t2 = opts.threshold * opts.threshold;
    // The inlier threshold in image j's normalised coordinates, for the homography test.
    let plane_tol2 = t2 * tj[(0, 0)] * tj[(0, 0)];
    let mut rng = StdRng::seed_from_u64(opts.seed);
    let mut best: Option<(Matrix3<f64>, f64, usize)> = None;
    let (mut degenerate, mut imaginary, mut lo) = (0, 0, 0);
    let mut needed = opts.max_iterations;
    let mut it = 0;
    while it < needed.min(opts.max_iterations) {
        it += 1;
        let mut idx = [0usize; 7];
        for k in 0..7 {
            loop {
                let c = rng.random_range(0..n);
                if !idx[..k].contains(&c) {
                    idx[k] = c;
                    break;
                }
            }
        }
        let si: [Vector3<f64>; 7] = idx.map(|k| xi[k]);
        let sj: [Vector3<f64>; 7] = idx.map(|k| xj[k]);
        if collinear_sample(&si, &sj) {
            degenerate += 1;
            continue;
        }
        for fnorm in seven_point(&si, &sj) {
            if plane_degenerate(&fnorm, &si, &sj, plane_tol2) {
                degenerate += 1;
                continue;
            }
            let f = tj.transpose() * fnorm * ti;
            let f = f / f.norm();
            if let Some(check) = &opts.real_focal_check {
                if !real_focals(&f, check) {
                    imaginary += 1;
                    continue;
                }
            }
            let (s, count) = score(&f, points_i, points_j, t2);
            if best.as_ref().is_none_or(|b| s < b.1) {
                lo += 1;
                let g = local_optimise(&f, points_i, points_j, t2);
                let (gs, gc) = score(&g, points_i, points_j, t2);
                let (f, s, count) = if gs < s { (g, gs, gc) } else { (f, s, count) };
                best = Some((f, s, count));
                // Adaptive stopping: enough samples to draw an all-inlier one with `confidence`.
                let w = count as f64 / n as f64;
                let p_good = w.powi(7);
                needed = if p_good >= 1.0 - 1e-12 {
                    it
                } else if p_good <= 0.0 {
                    opts.max_iterations
                } else {
                    ((1.0 - opts.confidence).ln() / (1.0 - p_good).ln()).ceil().max(1.0) as usize
                };
            }
        }
    }
    let Some((mut f, _, _)) = best else {
        return Err(Error::degenerate(format!(
            "no valid hypothesis in {it} samples ({degenerate} degenerate, {imaginary} with imaginary focal lengths)"
        )));
    };
    let mut refined = false;
    if opts.refine {
        let (ia, ib) = inlier_subset(&f, points_i, points_j, t2);
        if ia.len() >= 8 {
            if let Ok(ml) = optimal_fundamental(&ia, &ib, &OptimalOptions::default()) {
                // Keep the ML F unless it loses inliers (it is fitted to a fixed inlier set).
                if score(&ml.f, points_i, points_j, t2).1 >= inlier_subset(&f, points_i, points_j, t2).0.len() * 98 / 100 {
                    f = ml.f;
                    refined = ml.converged;
                }
            }
        }
    }
    let inliers: Vec<bool> = points_i.iter().zip(points_j).map(|(p, q)| sampson_sq(&f, p, q) < t2).collect();
    let num_inliers = inliers.iter().filter(|&&b| b).count();
    let mean_sampson_px = points_i
        .iter()
        .zip(points_j)
        .zip(&inliers)
        .filter(|(_, &ok)| ok)
        .map(|((p, q), _)| sampson_sq(&f, p, q).sqrt())
        .sum::<f64>()
        / num_inliers.max(1) as f64;
    Ok(RansacResult {
        f,
        inliers,
        num_inliers,
        mean_sampson_px,
        iterations: it,
        degenerate_samples: degenerate,
        imaginary_rejected: imaginary,
        local_optimisations: lo,
        refined,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::cross_matrix;

    #[test]
    fn a_match_at_both_epipoles_is_no_inlier_and_scores_the_truncation() {
        // A translation along the optical axis: both epipoles at the origin.
        let f = cross_matrix(&Vector3::z());
        assert_eq!(sampson_sq(&f, &[0.0, 0.0], &[0.0, 0.0]), f64::INFINITY);
        // (3, 1) <-> (3, 1) lies on its epipolar line: error 0, an inlier.
        let (a, b) = ([[0.0, 0.0], [3.0, 1.0]], [[0.0, 0.0], [3.0, 1.0]]);
        assert_eq!(score(&f, &a, &b, 4.0), (4.0, 1));
        assert_eq!(inlier_subset(&f, &a, &b, 4.0).0, vec![[3.0, 1.0]]);
    }
}
