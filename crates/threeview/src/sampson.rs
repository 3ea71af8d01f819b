//! The Sampson error of a match to a fundamental matrix, the one definition every estimator and
//! diagnostic uses: `b^T F a / |(g1, g2, h1, h2)|` with `g = F a`, `h = F^T b` (homogeneous
//! points with third coordinate 1, in any common frame: pixels, centred or normalised), the
//! first-order distance of the match to the variety `b^T F a = 0`.
//!
//! It is undefined where its denominator vanishes (the match at both epipoles, or F zero):
//! [`sampson`] returns `None` there, and each caller says what such a match is to it (never an
//! inlier, an infinite cost, no residual at all).

use nalgebra::{Matrix3, Vector3};

/// The parts of one match's Sampson error.
#[derive(Debug, Clone, Copy)]
pub struct Sampson {
    /// The algebraic residual `b^T F a`.
    pub residual: f64,
    /// `g1^2 + g2^2 + h1^2 + h2^2`, positive.
    pub gradient_sq: f64,
    g: Vector3<f64>,
    h: Vector3<f64>,
}

/// The Sampson error's parts of the match `a` (image i) <-> `b` (image j) for `b^T F a = 0`,
/// `None` where its denominator is not positive (zero or NaN).
#[inline]
pub fn sampson(f: &Matrix3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> Option<Sampson> {
    let g = f * a;
    let h = f.transpose() * b;
    let gradient_sq = g.x * g.x + g.y * g.y + h.x * h.x + h.y * h.y;
    (gradient_sq > 0.0).then(|| Sampson { residual: b.dot(&g), gradient_sq, g, h })
}

impl Sampson {
    /// The signed error, pixels when the points are.
    #[inline]
    pub fn error(&self) -> f64 {
        self.residual / self.gradient_sq.sqrt()
    }

    /// The signed error with the residual's gradients taken through `ja` and `jb`, the Jacobians
    /// (2x2, row-major) of `a` and `b` with respect to the observations they were computed from
    /// (an undistortion's): the Sampson error in the observed pixels. None where that gradient vanishes.
    #[inline]
    pub fn error_through(&self, ja: &[[f64; 2]; 2], jb: &[[f64; 2]; 2]) -> Option<f64> {
        // d(b^T F a)/da = F^T b (h), d/db = F a (g); J^T of each.
        let t = |j: &[[f64; 2]; 2], v: &Vector3<f64>| [j[0][0] * v.x + j[1][0] * v.y, j[0][1] * v.x + j[1][1] * v.y];
        let (ga, gb) = (t(ja, &self.h), t(jb, &self.g));
        let n2 = ga[0] * ga[0] + ga[1] * ga[1] + gb[0] * gb[0] + gb[1] * gb[1];
        (n2 > 0.0).then(|| self.residual / n2.sqrt())
    }

    /// The squared error, `residual^2 / gradient_sq` (RANSAC's scores and thresholds).
    #[inline]
    pub fn squared(&self) -> f64 {
        self.residual * self.residual / self.gradient_sq
    }

    /// The signed error and its gradient with respect to F (of the match `a`, `b` it was
    /// computed for): `b a^T / n - (e / n^3) (P g a^T + b (P h)^T)`, `P = diag(1, 1, 0)`.
    #[inline]
    pub fn error_and_gradient(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> (f64, Matrix3<f64>) {
        let (e, n2) = (self.residual, self.gradient_sq);
        let n = n2.sqrt();
        let pg = Vector3::new(self.g.x, self.g.y, 0.0);
        let ph = Vector3::new(self.h.x, self.h.y, 0.0);
        let grad = (b * a.transpose()) / n - (pg * a.transpose() + b * ph.transpose()) * (e / (n2 * n));
        (e / n, grad)
    }
}

/// The signed error and its gradient with respect to F, `None` where the error is undefined.
#[inline]
pub fn sampson_with_gradient(f: &Matrix3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> Option<(f64, Matrix3<f64>)> {
    sampson(f, a, b).map(|s| s.error_and_gradient(a, b))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::{cross_matrix, rotation_exp};

    /// `K1^-T [t]x R K0^-1` of two cameras (focal lengths 900 and 1100 px), the second turned by
    /// `angle` (radians) about a tilted axis.
    pub(crate) fn fundamental(angle: f64) -> Matrix3<f64> {
        let r = rotation_exp(&(Vector3::new(0.2, -1.0, 0.3).normalize() * angle));
        let t = Vector3::new(0.8, 0.1, 0.2);
        let k_inv = |f: f64| Matrix3::new(1.0 / f, 0.0, 0.0, 0.0, 1.0 / f, 0.0, 0.0, 0.0, 1.0);
        k_inv(1100.0).transpose() * cross_matrix(&t) * r * k_inv(900.0)
    }

    #[test]
    fn the_sampson_gradient_matches_central_differences() {
        let f = fundamental(-0.2);
        let (a, b) = (Vector3::new(120.0, -40.0, 1.0), Vector3::new(-75.0, 210.0, 1.0));
        let (_, grad) = sampson_with_gradient(&f, &a, &b).unwrap();
        let error = |f: &Matrix3<f64>| sampson(f, &a, &b).unwrap().error();
        for r in 0..3 {
            for c in 0..3 {
                // Entries differ by orders of magnitude (1/f^2 against 1): a relative step each.
                let h = 1e-6 * f[(r, c)].abs();
                let mut fp = f;
                fp[(r, c)] += h;
                let mut fm = f;
                fm[(r, c)] -= h;
                let numeric = (error(&fp) - error(&fm)) / (2.0 * h);
                assert!((numeric - grad[(r, c)]).abs() < 1e-6 * grad[(r, c)].abs(), "entry ({r},{c}): {numeric} against {}", grad[(r, c)]);
            }
        }
    }

    #[test]
    fn the_error_its_square_and_the_gradient_agree_and_the_epipoles_have_none() {
        let f = fundamental(0.3);
        let (a, b) = (Vector3::new(-310.0, 95.0, 1.0), Vector3::new(40.0, -260.0, 1.0));
        let s = sampson(&f, &a, &b).unwrap();
        assert!(s.error().abs() > 1.0, "the test needs a match off its epipolar line");
        assert!((s.error() * s.error() / s.squared() - 1.0).abs() < 1e-14);
        assert_eq!(s.error_and_gradient(&a, &b).0.to_bits(), s.error().to_bits());
        // At both epipoles F a = 0 and F^T b = 0 (exactly, for a pure translation along z): the
        // error is undefined, neither 0 nor infinite.
        let translation = cross_matrix(&Vector3::z());
        assert!(sampson(&translation, &Vector3::z(), &Vector3::z()).is_none());
        assert!(sampson(&translation, &Vector3::z(), &b).is_some());
        assert!(sampson(&Matrix3::zeros(), &a, &b).is_none());
        assert!(sampson(&(f * f64::NAN), &a, &b).is_none());
    }
}
