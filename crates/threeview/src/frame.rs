//! Conversions between the boundary convention (OpenCV pixels) and the paper's frame.
//!
//! Boundary: pixel coordinates with x right, y down, pixel centres at integers (OpenCV
//! keypoints); fundamental matrices as `cv2.findFundamentalMat(pts_i, pts_j)` returns them,
//! `x_j^T F_ij x_i = 0`, any sign and scale. Paper (Eq. 1): `(x_i, F_ij x_j) = 0` with
//! `x = ((u - cx)/f0, (v - cy)/f0, 1)`, F of unit Frobenius norm. With `A = [[f0,0,cx],[0,f0,cy],
//! [0,0,1]]` (pixel = A x), the paper's matrix is `A_i^T F_ij^T A_j`, normalised.

use crate::error::{Error, Result};
use crate::geometry::smallest_eigenvector;
use nalgebra::{Matrix3, Vector2, Vector3};

/// Pixel-from-paper matrix `A` of one image.
pub fn pixel_from_paper(pp: &Vector2<f64>, f0: f64) -> Matrix3<f64> {
    Matrix3::new(f0, 0.0, pp.x, 0.0, f0, pp.y, 0.0, 0.0, 1.0)
}

/// Largest allowed ratio sigma3 / sigma2 of a fundamental matrix; above it F is not rank 2.
pub const MAX_RANK_DEFECT: f64 = 0.1;

/// Checks an OpenCV-convention F and returns its paper-frame, rank-2, unit-norm counterpart.
///
/// F must be finite and non-zero, of rank 2 up to `sigma3 <= 0.1 sigma2` (a matrix from a
/// linear estimator without rank enforcement passes; a matrix of rank 3 or <= 1 does not); it
/// is projected to rank 2 by zeroing its smallest singular value.
pub fn paper_fundamental(f: &Matrix3<f64>, pp_i: &Vector2<f64>, pp_j: &Vector2<f64>, f0: f64, name: &str) -> Result<Matrix3<f64>> {
    if !f.iter().all(|v| v.is_finite()) {
        return Err(Error::invalid(name, "contains NaN or infinity"));
    }
    let norm = f.norm();
    if !(norm > 0.0) {
        return Err(Error::invalid(name, "is the zero matrix"));
    }
    let m = pixel_from_paper(pp_i, f0).transpose() * (f / norm).transpose() * pixel_from_paper(pp_j, f0);
    let m = m / m.norm();
    // Singular vectors of sigma3 as null vectors of M M^T and M^T M (no full SVD needed);
    // sigma1^2, sigma2^2 from the invariants of M^T M once sigma3 is known.
    let (u3, _) = smallest_eigenvector(&(m * m.transpose()));
    let (v3, _) = smallest_eigenvector(&(m.transpose() * m));
    let s3 = u3.dot(&(m * v3));
    let a = m.transpose() * m;
    let sum12 = (1.0 - s3 * s3).max(0.0);
    let second_invariant = 0.5 * (a.trace().powi(2) - (a * a).trace());
    let prod12 = (second_invariant - s3 * s3 * sum12).max(0.0);
    let s2 = (0.5 * (sum12 - (sum12 * sum12 - 4.0 * prod12).max(0.0).sqrt())).max(0.0).sqrt();
    let s1 = (sum12 - s2 * s2).max(0.0).sqrt();
    let s3 = s3.abs();
    if !(s1.is_finite() && s2.is_finite() && s3.is_finite()) {
        return Err(Error::invalid(name, "its singular values could not be computed"));
    }
    if !(s2 > 1e-10 * s1) {
        return Err(Error::invalid(name, format!("has rank <= 1 (singular values {s1:.3e}, {s2:.3e}, {s3:.3e})")));
    }
    if s3 > MAX_RANK_DEFECT * s2 {
        return Err(Error::invalid(
            name,
            format!("is far from rank 2 (sigma3/sigma2 = {:.3} > {MAX_RANK_DEFECT})", s3 / s2),
        ));
    }
    // Subtract the smallest singular component instead of rebuilding U S V^T: the change is
    // of the size of sigma3 and no rounding of a full decomposition enters F.
    let r2 = m - u3 * v3.transpose() * u3.dot(&(m * v3));
    Ok(r2 / r2.norm())
}

/// Paper-frame vector `((u - cx)/scale, (v - cy)/scale, 1)` of a pixel.
pub fn paper_point(p: &[f64; 2], pp: &Vector2<f64>, scale: f64) -> Vector3<f64> {
    Vector3::new((p[0] - pp.x) / scale, (p[1] - pp.y) / scale, 1.0)
}

/// Largest pixel coordinate accepted: no sensor is near 1e8 px, and beyond it the squared
/// distances of the correction and the residuals overflow or lose all precision (a point at
/// 1e180 px was returned as converged before this bound; found by fuzzing).
pub const MAX_PIXEL: f64 = 1e8;

/// Validates one pixel position: finite and within [`MAX_PIXEL`].
pub fn check_pixel(p: &[f64; 2]) -> std::result::Result<(), &'static str> {
    if !(p[0].is_finite() && p[1].is_finite()) {
        Err("is NaN or infinite")
    } else if !(p[0].abs() <= MAX_PIXEL && p[1].abs() <= MAX_PIXEL) {
        Err("is farther than 1e8 px from the image origin")
    } else {
        Ok(())
    }
}

/// Whether every point passes [`check_pixel`]: one comparison per coordinate (NaN fails it).
pub fn points_in_range(points: &[[f64; 2]]) -> bool {
    points.iter().all(|p| p[0].abs() <= MAX_PIXEL && p[1].abs() <= MAX_PIXEL)
}

/// Validates a pixel point list.
pub fn check_points(points: &[[f64; 2]], name: &str) -> Result<()> {
    if points_in_range(points) {
        return Ok(());
    }
    for (i, p) in points.iter().enumerate() {
        check_pixel(p).map_err(|problem| Error::invalid(name, format!("point {i} {problem}")))?;
    }
    Ok(())
}
