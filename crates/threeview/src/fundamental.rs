//! Fundamental matrices from point matches.
//!
//! For now the Hartley-normalised linear 8-point method (R. Hartley, "In defense of the
//! eight-point algorithm", TPAMI 1997) with the rank-2 constraint imposed by SVD. It is the
//! initial value of the optimal (EFNS) and robust estimators the paper relies on; those are
//! not implemented yet. OpenCV convention: `x_j^T F x_i = 0`.
//!
//! When does it fail: fewer than 8 matches, or all points on a plane or a line (the design
//! matrix then has a null space of dimension > 1).

use crate::error::{Error, Result};
use nalgebra::{Matrix3, SMatrix, Vector3};

/// Similarity taking points to centroid 0 and mean distance sqrt(2).
fn normalising_transform(p: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    let n = p.len() as f64;
    let (cx, cy) = p.iter().fold((0.0, 0.0), |(a, b), q| (a + q[0] / n, b + q[1] / n));
    let mean_dist = p.iter().map(|q| ((q[0] - cx).powi(2) + (q[1] - cy).powi(2)).sqrt()).sum::<f64>() / n;
    if !(mean_dist > 0.0 && mean_dist.is_finite()) {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean_dist;
    Some(Matrix3::new(s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0))
}

/// Normalised 8-point F of at least 8 matches, unit Frobenius norm, rank 2.
pub fn eight_point(points_i: &[[f64; 2]], points_j: &[[f64; 2]]) -> Result<Matrix3<f64>> {
    if points_i.len() != points_j.len() {
        return Err(Error::invalid("points", format!("{} points in image i, {} in image j", points_i.len(), points_j.len())));
    }
    if points_i.len() < 8 {
        return Err(Error::TooFewMatches { pair: (0, 1), got: points_i.len(), needed: 8 });
    }
    crate::frame::check_points(points_i, "points_i")?;
    crate::frame::check_points(points_j, "points_j")?;
    let (Some(ti), Some(tj)) = (normalising_transform(points_i), normalising_transform(points_j)) else {
        return Err(Error::degenerate("all points of an image coincide"));
    };
    // Normal equations A^T A of the 9-column design matrix; its smallest eigenvector is F.
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (a, b) in points_i.iter().zip(points_j) {
        let pa = ti * Vector3::new(a[0], a[1], 1.0);
        let pb = tj * Vector3::new(b[0], b[1], 1.0);
        let row = SMatrix::<f64, 9, 1>::from_fn(|k, _| pb[k / 3] * pa[k % 3]);
        ata += row * row.transpose();
    }
    let eig = ata.symmetric_eigen();
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let (l0, l1) = (eig.eigenvalues[order[0]], eig.eigenvalues[order[1]]);
    if !(l1 > 1e-12 * eig.eigenvalues[order[8]]) || !(l0 < l1) {
        return Err(Error::degenerate("the matches do not determine F (planar or collinear points)"));
    }
    let v = eig.eigenvectors.column(order[0]);
    let f = Matrix3::from_fn(|r, c| v[3 * r + c]);
    let svd = f.svd_unordered(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else { return Err(Error::degenerate("SVD of F failed")) };
    let k = svd.singular_values.imin();
    let f = f - u.column(k) * vt.row(k) * svd.singular_values[k];
    let f = tj.transpose() * f * ti;
    let norm = f.norm();
    if !(norm > 0.0 && norm.is_finite()) {
        return Err(Error::degenerate("the 8-point F vanished"));
    }
    Ok(f / norm)
}
