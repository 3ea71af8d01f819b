//! Two-view self-calibration and relative pose: the baseline the paper compares against
//! ("2view01" etc. of Sec. 10), and the per-pair building blocks of the three-view motion.
//!
//! Paper frame throughout: `(x_i, F x_j) = 0`, `x = (x/f0, y/f0, 1)` from the principal point.
//!
//! When does it fail: the closed form divides by `(k, F k)`, which vanishes when the two
//! optical axes meet (a fixating pair, paper Fig. 1): the focal lengths are then undetermined
//! from one F, and near fixation they are very sensitive to noise ("imaginary focal lengths").

use crate::error::{Error, Result};
use crate::geometry::{cross_matrix, rotation_maximising_trace, smallest_eigenvector};
use nalgebra::{Matrix3, Vector3};

/// Both `x = (f0/f)^2 - 1` of one pair in closed form: the minimum of `K_ij` of Eq. (4) is 0
/// (Bougnoux's formula in the form of Kanatani & Matsunaga 2000 / Kanatani et al. 2006):
///
/// `xi  = (|F k|^2 - (k, F F^T F k) |e' x k|^2 / (k, F k)) / (|e' x k|^2 |F^T k|^2 - (k, F k)^2)`
/// `eta = (|F^T k|^2 - (k, F F^T F k) |e x k|^2 / (k, F k)) / (|e x k|^2 |F k|^2 - (k, F k)^2)`
///
/// with `e` and `e'` the unit epipoles (`F^T e = 0`, `F e' = 0`). Returns `(xi, eta)`; they are
/// not checked against -1 here (see [`crate::focal::focal_over_f0`]).
pub fn bougnoux_x(f: &Matrix3<f64>) -> Result<(f64, f64)> {
    let k = Vector3::z();
    let (e, _) = smallest_eigenvector(&(f * f.transpose()));
    let (ep, _) = smallest_eigenvector(&(f.transpose() * f));
    let fk = f * k;
    let ftk = f.transpose() * k;
    let kfk = f[(2, 2)];
    let d = k.dot(&(f * f.transpose() * fk));
    let exk = e.cross(&k).norm_squared();
    let epxk = ep.cross(&k).norm_squared();
    let scale = f.norm_squared();
    if kfk.abs() <= 1e-12 * scale.sqrt() {
        return Err(Error::degenerate(
            "the optical axes of the pair meet ((k, F k) = 0, a fixating pair): one fundamental \
             matrix does not determine the two focal lengths",
        ));
    }
    let den_xi = epxk * ftk.norm_squared() - kfk * kfk;
    let den_eta = exk * fk.norm_squared() - kfk * kfk;
    if den_xi.abs() <= 1e-14 * scale * scale || den_eta.abs() <= 1e-14 * scale * scale {
        return Err(Error::degenerate(
            "the Bougnoux formula is singular for this pair (epipole at the principal point)",
        ));
    }
    let xi = (fk.norm_squared() - d * epxk / kfk) / den_xi;
    let eta = (ftk.norm_squared() - d * exk / kfk) / den_eta;
    if !(xi.is_finite() && eta.is_finite()) {
        return Err(Error::degenerate("the Bougnoux formula gave a non-finite value"));
    }
    Ok((xi, eta))
}

/// One pair's relative motion recovered from its essential matrix and matches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairMotion {
    /// Axes of camera j in the frame of camera i (the paper's R: `x_i ~ X`, `x_j ~ R^T (X - t)`).
    pub rotation: Matrix3<f64>,
    /// Unit vector to the centre of camera j in the frame of camera i.
    pub translation: Vector3<f64>,
    /// +1 or -1: the sign by which E must be multiplied so that `E ~ t x R` with the points in
    /// front of both cameras.
    pub essential_sign: f64,
    /// |sum of Eq. (12) terms| / sum of their absolute values, in [0, 1]; 1 = unanimous.
    pub sign_margin: f64,
    /// Fraction of matches in front of both cameras for the returned motion.
    pub in_front: f64,
}

/// Minimum matches per pair for the sign tests (Eq. 12 and the depth test).
pub const MIN_SIGN_MATCHES: usize = 5;

/// Below this margin the matches do not agree on the sign of Eq. (12) (55 % against 45 %).
pub const MIN_SIGN_MARGIN: f64 = 0.1;

/// Sign of Eq. (12) for one pair: `sum_a |t, x_a, E x'_a|`, with the margin of agreement.
pub fn triple_product_sign(
    t: &Vector3<f64>,
    e: &Matrix3<f64>,
    xi: &[Vector3<f64>],
    xj: &[Vector3<f64>],
) -> (f64, f64) {
    // t . (a x E b) = a^T K b with K = -[t]x E, formed once.
    let k = -cross_matrix(t) * e;
    let (mut sum, mut abs) = (0.0, 0.0);
    for (a, b) in xi.iter().zip(xj) {
        let s = a.dot(&(k * b));
        sum += s;
        abs += s.abs();
    }
    let margin = if abs > 0.0 { sum.abs() / abs } else { 0.0 };
    (sum.signum(), margin)
}

/// Votes of the matches for the motion `(R, t)`: +1 for each point in front of both cameras,
/// -1 for each point behind both, 0 otherwise; returns (sum of votes, fraction in front).
/// Depths from `Z_i x_i - Z_j R x_j = t`.
pub fn depth_votes(r: &Matrix3<f64>, t: &Vector3<f64>, xi: &[Vector3<f64>], xj: &[Vector3<f64>]) -> (f64, f64) {
    let (front, behind) = depth_counts(r, t, xi, xj);
    let frac = if xi.is_empty() { 0.0 } else { front as f64 / xi.len() as f64 };
    (front as f64 - behind as f64, frac)
}

/// Matches in front of both cameras and behind both, for `(R, t)`; for `(R, -t)` the two
/// counts swap.
fn depth_counts(r: &Matrix3<f64>, t: &Vector3<f64>, xi: &[Vector3<f64>], xj: &[Vector3<f64>]) -> (usize, usize) {
    let (mut front, mut behind) = (0usize, 0usize);
    for (a, b) in xi.iter().zip(xj) {
        let rb = r * b;
        let n = a.cross(&rb);
        let zi = t.cross(&rb).dot(&n);
        let zj = t.cross(a).dot(&n);
        if zi > 0.0 && zj > 0.0 {
            front += 1;
        } else if zi < 0.0 && zj < 0.0 {
            behind += 1;
        }
    }
    (front, behind)
}

/// Relative motion of one pair from its essential matrix (Secs. 4-6 restricted to one pair):
/// t from the null space of E^T, its sign compatible with E by Eq. (12), R maximising
/// tr[K^T R] with K = -t x E (Eq. 17, 18), then the depth test to pick between the two mirror
/// solutions (t, R) and (-t, R), i.e. to fix the unknown sign of E.
pub fn pair_motion(e: &Matrix3<f64>, xi: &[Vector3<f64>], xj: &[Vector3<f64>], pair: (usize, usize)) -> Result<PairMotion> {
    if xi.len() < MIN_SIGN_MATCHES || xj.len() != xi.len() {
        return Err(Error::TooFewMatches { pair, got: xi.len().min(xj.len()), needed: MIN_SIGN_MATCHES });
    }
    let (mut t, _) = smallest_eigenvector(&(e * e.transpose()));
    let (sign, sign_margin) = triple_product_sign(&t, e, xi, xj);
    if sign_margin < MIN_SIGN_MARGIN {
        return Err(Error::degenerate(format!(
            "pair ({}, {}): the matches do not agree on the sign of Eq. (12) (margin {sign_margin:.3})",
            pair.0, pair.1
        )));
    }
    t *= sign;
    let rotation = rotation_maximising_trace(&(-cross_matrix(&t) * e));
    let (front, behind) = depth_counts(&rotation, &t, xi, xj);
    let n = xi.len() as f64;
    let (translation, essential_sign, in_front) =
        if front >= behind { (t, 1.0, front as f64 / n) } else { (-t, -1.0, behind as f64 / n) };
    Ok(PairMotion { rotation, translation, essential_sign, sign_margin, in_front })
}
