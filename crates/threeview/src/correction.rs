//! Optimal correction of matched points (paper Sec. 8, Eqs. 21-24, Appendix A.2) and its
//! two-view special case (Kanatani, Sugaya & Niitsuma, "Triangulation from two views
//! revisited: Hartley-Sturm vs. optimal correction", BMVC 2008).
//!
//! The observed points are moved by the least total squared distance so that they satisfy the
//! epipolar equations of the estimated cameras exactly; triangulating the corrected points is
//! then exact, and the correction is the reprojection error of the optimal 3-D point.
//!
//! Misprints corrected (see `docs/errata.md`): in Eq. (22) the entries (2,3), (3,1), (3,2) of
//! the 3x3 matrix must be `(P E02^T x, E12^T x')`, `(P E12 x'', E01^T x)`,
//! `(P E12^T x', E02^T x)` (the matrix is symmetric, the Gram matrix of the constraint
//! gradients); in Eq. (23) the last line is `x~'' = l' P E02^T x^ + l'' P E12^T x^'`; in Eq.
//! (24) `x^' = x' - x~'` and `x^'' = x'' - x~''`.
//!
//! Deviation from the paper: the paper writes the vectors with each camera's focal length
//! (`(x/f, y/f, 1)`), which minimises the sum of `|dx_i|^2 / f_i^2` and so weights the images
//! unequally when the focal lengths differ. Here every image uses one common scale `s`
//! (`(x/s, y/s, 1)` from the principal point) and the pixel-frame matrices
//! `F_ij ~ diag(1,1,f_i/s) E_ij diag(1,1,f_j/s)`, so the quantity minimised is the reprojection
//! error in pixels, the one users and bundle adjustment measure.
//!
//! When does it fail: the three constraint gradients are dependent for a point on the trifocal
//! plane (the plane of the three camera centres), where three epipolar equations no longer
//! determine a unique 3-D point; the Gram matrix is then singular and the point is reported as
//! not converged.

use nalgebra::{Matrix3, Vector3};

/// `P_k = diag(1, 1, 0)` applied to a vector.
#[inline]
fn pk(v: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, v.y, 0.0)
}

/// Bound on the correction iterations (the paper iterates until E stops decreasing; in
/// practice 2-4 iterations reach machine precision).
pub const MAX_CORRECTION_ITERATIONS: usize = 30;

/// Movement of the corrected points (normalised units, ~1e-11 px) below which the iteration
/// has converged to rounding.
const STEP_TOLERANCE: f64 = 1e-9;

/// A corrected point: positions in the normalised frame and the iterations used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corrected<const N: usize> {
    pub x: [Vector3<f64>; N],
    pub iterations: usize,
    pub converged: bool,
}

/// Three-view optimal correction (Sec. 8, procedure (1)-(5), corrected). `f` are the
/// normalised-frame matrices of the pairs (0,1), (0,2), (1,2) with `(x_i, F_ij x_j) = 0`.
pub fn correct_three_view(f: &[Matrix3<f64>; 3], x: &[Vector3<f64>; 3]) -> Corrected<3> {
    let [e01, e02, e12] = f;
    let (e01t, e02t, e12t) = (e01.transpose(), e02.transpose(), e12.transpose());
    let mut xh = *x;
    let mut xt = [Vector3::zeros(); 3];
    let mut e0 = f64::INFINITY;
    for it in 1..=MAX_CORRECTION_ITERATIONS {
        // u = E x^ products, each used by the matrix (through P_k) and by the right side.
        let (u1, v1) = (e01 * xh[1], e01t * xh[0]);
        let (u2, v2) = (e02 * xh[2], e02t * xh[0]);
        let (u3, v3) = (e12 * xh[2], e12t * xh[1]);
        let (a1, b1, a2, b2, a3, b3) = (pk(u1), pk(v1), pk(u2), pk(v2), pk(u3), pk(v3));
        let m = [
            [a1.dot(&a1) + b1.dot(&b1), a1.dot(&a2), b1.dot(&a3)],
            [0.0, a2.dot(&a2) + b2.dot(&b2), b2.dot(&b3)],
            [0.0, 0.0, a3.dot(&a3) + b3.dot(&b3)],
        ];
        // Right side of Eq. (22); x^ + x~ = x, so (x^, E x^') + (x~, E x^') = (x, E x^').
        let rhs = [x[0].dot(&u1) + xt[1].dot(&v1), x[0].dot(&u2) + xt[2].dot(&v2), x[1].dot(&u3) + xt[2].dot(&v3)];
        let Some(l) = solve_symmetric3(&m, &rhs) else {
            return Corrected { x: xh, iterations: it, converged: false };
        };
        xt = [a1 * l[0] + a2 * l[1], b1 * l[0] + a3 * l[2], b2 * l[1] + b3 * l[2]];
        match step(x, &mut xh, &xt, &mut e0) {
            Step::Continue => {}
            Step::Done(converged) => return Corrected { x: xh, iterations: it, converged },
        }
    }
    Corrected { x: xh, iterations: MAX_CORRECTION_ITERATIONS, converged: false }
}

enum Step {
    Continue,
    Done(bool),
}

/// Steps (4)-(5) of Sec. 8: `x^ = x - x~`, E = sum |x~|^2, and the stopping rule: E stops
/// changing, or (for tiny corrections, where E carries the rounding of the epipolar residual)
/// the points stop moving; non-finite E stops unconverged.
fn step<const N: usize>(x: &[Vector3<f64>; N], xh: &mut [Vector3<f64>; N], xt: &[Vector3<f64>; N], e0: &mut f64) -> Step {
    let new: [Vector3<f64>; N] = std::array::from_fn(|i| x[i] - xt[i]);
    let moved = (0..N).map(|i| (new[i] - xh[i]).amax()).fold(0.0, f64::max);
    *xh = new;
    let e: f64 = xt.iter().map(|v| v.norm_squared()).sum();
    if !e.is_finite() {
        return Step::Done(false);
    }
    if (*e0 - e).abs() <= 1e-12 * e + 1e-28 || moved <= STEP_TOLERANCE {
        return Step::Done(true);
    }
    *e0 = e;
    Step::Continue
}

/// Solves a symmetric positive-definite 3x3 system given by its upper triangle (Cramer's rule;
/// `None` when it is singular to working precision).
fn solve_symmetric3(m: &[[f64; 3]; 3], b: &[f64; 3]) -> Option<[f64; 3]> {
    let (a, bb, c, d, e, f) = (m[0][0], m[0][1], m[0][2], m[1][1], m[1][2], m[2][2]);
    let c00 = d * f - e * e;
    let c01 = c * e - bb * f;
    let c02 = bb * e - c * d;
    let det = a * c00 + bb * c01 + c * c02;
    let scale = a.abs().max(d.abs()).max(f.abs());
    if !(det.abs() > 1e-14 * scale * scale * scale) {
        return None;
    }
    let c11 = a * f - c * c;
    let c12 = bb * c - a * e;
    let c22 = a * d - bb * bb;
    let inv = 1.0 / det;
    Some([
        (c00 * b[0] + c01 * b[1] + c02 * b[2]) * inv,
        (c01 * b[0] + c11 * b[1] + c12 * b[2]) * inv,
        (c02 * b[0] + c12 * b[1] + c22 * b[2]) * inv,
    ])
}

/// Two-view optimal correction (Kanatani-Sugaya-Niitsuma 2008): the one-constraint case of the
/// procedure above, `(x, F x') = 0`.
pub fn correct_two_view(f: &Matrix3<f64>, x: &[Vector3<f64>; 2]) -> Corrected<2> {
    let mut xh = *x;
    let mut xt = [Vector3::zeros(); 2];
    let mut e0 = f64::INFINITY;
    for it in 1..=MAX_CORRECTION_ITERATIONS {
        let (u, v) = (f * xh[1], f.transpose() * xh[0]);
        let (a, b) = (pk(u), pk(v));
        let den = a.norm_squared() + b.norm_squared();
        if !(den > 0.0) {
            return Corrected { x: xh, iterations: it, converged: false };
        }
        let num = x[0].dot(&u) + xt[1].dot(&v);
        let l = num / den;
        xt = [a * l, b * l];
        match step(x, &mut xh, &xt, &mut e0) {
            Step::Continue => {}
            Step::Done(converged) => return Corrected { x: xh, iterations: it, converged },
        }
    }
    Corrected { x: xh, iterations: MAX_CORRECTION_ITERATIONS, converged: false }
}
