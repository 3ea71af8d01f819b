//! Small linear-algebra helpers shared by the stages of the paper.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// The matrix `[v]x` with `[v]x a = v x a`; `v x A` of the paper (column-wise cross product)
/// is `cross_matrix(v) * A`.
pub fn cross_matrix(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The rotation R maximising tr(K^T R) (the Proposition of Sec. 5, Eq. 18):
/// with K = V diag(s) U^T, R = V diag(1, 1, det(V U^T)) U^T.
///
/// nalgebra's 3x3 SVD is accurate to only ~1e-12 on the rank-2 K of Eq. (17), so the result is
/// polished by Newton steps of tr(K^T R exp([w]x)) (see [`newton_trace_rotation`]).
pub fn rotation_maximising_trace(k: &Matrix3<f64>) -> Matrix3<f64> {
    if let Some((r, true)) = rank_two_start(k).and_then(|warm| newton_trace_rotation(k, warm)) {
        return r;
    }
    // `svd_unordered`: the ordered variant panics on NaN; callers check finiteness.
    let svd = k.svd_unordered(true, true);
    let (Some(v), Some(ut)) = (svd.u, svd.v_t) else { return Matrix3::repeat(f64::NAN) };
    let d = (v * ut).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * ut;
    newton_trace_rotation(k, r).map_or(r, |(polished, _)| polished)
}

/// A start for the maximiser when K is (nearly) of the form of Eq. (17), `K = s (I - t t^T) R`:
/// then `R = K/s + cof(K/s)` exactly, with `s = |K| / sqrt 2` and cof the cofactor matrix
/// (`cof(I - t t^T) = t t^T`, `cof(R) = R`); for `-K` the same formula gives the maximiser
/// `(2 t t^T - I) R`. A noisy K gives a near-rotation, orthonormalised here; Newton's steps then
/// reach the maximiser without the SVD (3x cheaper), or the SVD runs after all.
fn rank_two_start(k: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let s = k.norm() / std::f64::consts::SQRT_2;
    if !(s.is_finite() && s > 0.0) {
        return None;
    }
    let m = k / s;
    let (a, b, c) = (m.column(0).into_owned(), m.column(1).into_owned(), m.column(2).into_owned());
    let r = m + Matrix3::from_columns(&[b.cross(&c), c.cross(&a), a.cross(&b)]);
    let x = r.column(0).try_normalize(1e-12)?;
    let y = (r.column(1) - x * x.dot(&r.column(1))).try_normalize(1e-12)?;
    let z = x.cross(&y);
    (z.dot(&r.column(2)) > 0.0).then(|| Matrix3::from_columns(&[x, y, z]))
}

/// The same maximiser from a nearby rotation `warm` (the previous sweep's), by Newton steps
/// alone; falls back to the SVD when `warm` is not in the quadratic basin. In the alternation
/// of Sec. 7 this replaces most SVDs.
pub fn rotation_maximising_trace_from(k: &Matrix3<f64>, warm: &Matrix3<f64>) -> Matrix3<f64> {
    match newton_trace_rotation(k, *warm) {
        Some((r, true)) => r,
        _ => rotation_maximising_trace(k),
    }
}

/// Newton's method for max tr(K^T R exp([w]x)) from `r`: with M = R^T K,
/// w = (tr(M) I - sym(M))^-1 vee(M - M^T). Returns the rotation and whether the last step was
/// below 1e-15 (quadratic convergence reached); `None` if the Hessian is not positive
/// definite at `r` (not near a maximum).
fn newton_trace_rotation(k: &Matrix3<f64>, mut r: Matrix3<f64>) -> Option<(Matrix3<f64>, bool)> {
    for _ in 0..5 {
        let m = r.transpose() * k;
        let grad = Vector3::new(m[(2, 1)] - m[(1, 2)], m[(0, 2)] - m[(2, 0)], m[(1, 0)] - m[(0, 1)]);
        let hess = Matrix3::identity() * m.trace() - (m + m.transpose()) * 0.5;
        let w = hess.cholesky()?.solve(&grad);
        if !(w.amax() < 0.5) {
            return None;
        }
        r *= rotation_exp(&w);
        if !r.iter().all(|x| x.is_finite()) {
            return None;
        }
        if w.amax() < 1e-15 {
            return Some((r, true));
        }
    }
    Some((r, false))
}

/// Rodrigues' formula: the rotation by |w| about w.
pub fn rotation_exp(w: &Vector3<f64>) -> Matrix3<f64> {
    let th = w.norm();
    let wx = cross_matrix(w);
    if th < 1e-8 {
        return Matrix3::identity() + wx + wx * wx * 0.5;
    }
    Matrix3::identity() + wx * (th.sin() / th) + wx * wx * ((1.0 - th.cos()) / (th * th))
}

/// Unit eigenvector of a symmetric positive semi-definite 3x3 matrix for its smallest
/// eigenvalue, with that eigenvalue (its Rayleigh quotient).
///
/// The largest cross product of two rows is the exact null vector of a rank-2 matrix; a few
/// steps of shifted inverse iteration then converge to the smallest eigenvector of a
/// full-rank one (the matrices here are E E^T and F F^T, near rank 2). A full
/// eigendecomposition is ~5x slower and is kept as the fallback.
pub fn smallest_eigenvector(m: &Matrix3<f64>) -> (Vector3<f64>, f64) {
    let rows = [m.row(0).transpose(), m.row(1).transpose(), m.row(2).transpose()];
    let cands = [rows[0].cross(&rows[1]), rows[0].cross(&rows[2]), rows[1].cross(&rows[2])];
    let best = cands.iter().max_by(|a, b| a.norm_squared().total_cmp(&b.norm_squared())).copied().unwrap_or_default();
    let n = best.norm();
    let scale = m.norm();
    if n > 0.0 && n.is_finite() && scale.is_finite() {
        let mut v = best / n;
        if let Some(ch) = (m + Matrix3::identity() * (1e-14 * scale)).cholesky() {
            for _ in 0..8 {
                let w = ch.solve(&v);
                let wn = w.norm();
                if !(wn.is_finite() && wn > 0.0) {
                    break;
                }
                let w = if w.dot(&v) < 0.0 { -w / wn } else { w / wn };
                let change = (w - v).amax();
                v = w;
                if change < 1e-15 {
                    break;
                }
            }
        }
        if v.iter().all(|x| x.is_finite()) {
            return (v, v.dot(&(m * v)));
        }
    }
    let eig = SymmetricEigen::new(*m);
    let i = eig.eigenvalues.imin();
    (eig.eigenvectors.column(i).into_owned(), eig.eigenvalues[i])
}

/// Unit eigenvector and eigenvalue of the smallest eigenvalue of a symmetric 3x3 matrix, in
/// closed form: the eigenvalue from the characteristic cubic in its trigonometric form, the
/// vector as the largest cross product of two rows of `m - lambda I` (exact for a simple
/// eigenvalue). `None` for a non-finite matrix or a repeated smallest eigenvalue, whose
/// eigenvector is not unique. About 20x cheaper than nalgebra's iterative `SymmetricEigen`.
pub fn smallest_symmetric_eigenpair(m: &Matrix3<f64>) -> Option<(Vector3<f64>, f64)> {
    let q = m.trace() / 3.0;
    let b = m - Matrix3::identity() * q;
    let p = (b.norm_squared() / 6.0).sqrt();
    if !(p.is_finite() && p > 0.0) {
        return None;
    }
    let r = (b / p).determinant() / 2.0;
    let phi = r.clamp(-1.0, 1.0).acos() / 3.0;
    let lambda = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let shifted = m - Matrix3::identity() * lambda;
    let rows = [shifted.row(0).transpose(), shifted.row(1).transpose(), shifted.row(2).transpose()];
    let v = [rows[0].cross(&rows[1]), rows[0].cross(&rows[2]), rows[1].cross(&rows[2])]
        .into_iter()
        .max_by(|a, b| a.norm_squared().total_cmp(&b.norm_squared()))?;
    let n = v.norm();
    (n > 1e-12 * p * p && n.is_finite()).then(|| (v / n, lambda))
}

/// Rotation vector (axis times angle) of R, robust near 0 and pi and for matrices that are
/// orthogonal only to rounding (nalgebra's `acos` form returns NaN there).
pub fn rotation_log(r: &Matrix3<f64>) -> Vector3<f64> {
    let w = Vector3::new(r[(2, 1)] - r[(1, 2)], r[(0, 2)] - r[(2, 0)], r[(1, 0)] - r[(0, 1)]) * 0.5;
    let s = w.norm();
    let c = 0.5 * (r.trace() - 1.0);
    let angle = s.atan2(c);
    if s > 1e-6 || c > 0.0 {
        // sin(angle)/angle is well conditioned away from pi.
        if s < 1e-300 {
            return w;
        }
        return w * (angle / s);
    }
    // Near pi: the axis is the dominant column of (R + I) / 2 = a a^T (approximately).
    let b = (r + Matrix3::identity()) * 0.5;
    let k = b.diagonal().imax();
    let axis = b.column(k) / b[(k, k)].max(1e-300).sqrt();
    let axis = axis.normalize();
    let sign = if axis.dot(&w) < 0.0 { -1.0 } else { 1.0 };
    axis * (sign * angle)
}

/// Rotation angle of R (radians), robust near 0 and pi.
pub fn rotation_angle(r: &Matrix3<f64>) -> f64 {
    rotation_log(r).norm()
}

/// Angle between two vectors in radians (0 when either is zero).
pub fn angle_between(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let c = a.cross(b).norm();
    let d = a.dot(b);
    if c == 0.0 && d == 0.0 {
        0.0
    } else {
        c.atan2(d)
    }
}
