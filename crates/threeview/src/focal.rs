//! Focal lengths from three fundamental matrices (paper Sec. 3, Eqs. 3-8).
//!
//! Every function here works in the paper's frame: fundamental matrices with
//! `(x_i, F_ij x_j) = 0`, image vectors `(x/f0, y/f0, 1)` measured from the principal point,
//! unit Frobenius norm. The unknowns are `x = (f0/f)^2 - 1` (Eq. 3), one per camera.
//!
//! Kanatani's polynomial `K_ij` (Eq. 4) is, for `x, y > -1`, half the squared difference of
//! the two non-zero squared singular values of `E = diag(1,1,sqrt(1+x)) F diag(1,1,sqrt(1+y))`,
//! so it is non-negative there and zero exactly where `E` is an essential matrix. Below -1 the
//! diagonal factors are imaginary, `K_ij` can be negative and the sum of Eq. (5) is unbounded
//! below; the minimiser therefore never leaves the open box `x, y, z > -1`. If the cost keeps
//! decreasing towards that boundary the focal length is imaginary (`f -> infinity` at `x = -1`)
//! and the camera is named in the error.
//!
//! When does it fail: when the three cameras fixate simultaneously the Hessian of Eq. (5) is
//! singular at the minimum (paper, end of Sec. 3) and the focal lengths are not determined;
//! [`FocalSolution::hessian_eigenvalues`] and [`FocalSolution::condition`] expose this.

use crate::error::{Error, Result};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// Kanatani's polynomial `K_ij(x, y)` of Eq. (4), stored as coefficients `c[a][b]` of `x^a y^b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairPolynomial {
    pub c: [[f64; 3]; 3],
}

impl PairPolynomial {
    /// Coefficients of Eq. (4) for a paper-frame F (`x` belongs to the left image).
    ///
    /// With `a = (k, F k)`, `b = |F^T k|^2`, `c = |F k|^2`, `d = (k, F F^T F k)`,
    /// `e = |F F^T k|^2`, `g = |F^T F k|^2`, `h = |F F^T|^2`, `n = |F|^2`, Eq. (4) reads
    /// `a^4 x^2y^2 + 2a^2b x^2y + 2a^2c xy^2 + b^2x^2 + c^2y^2 + 4ad xy + 2e x + 2g y + h
    ///  - (a^2 xy + b x + c y + n)^2 / 2`, expanded here.
    pub fn from_fundamental(f: &Matrix3<f64>) -> Self {
        let k = Vector3::z();
        let fk = f * k;
        let ftk = f.transpose() * k;
        let a = f[(2, 2)];
        let b = ftk.norm_squared();
        let c = fk.norm_squared();
        let d = k.dot(&(f * f.transpose() * fk));
        let e = (f * ftk).norm_squared();
        let g = (f.transpose() * fk).norm_squared();
        let h = (f * f.transpose()).norm_squared();
        let n = f.norm_squared();
        let a2 = a * a;
        let mut coef = [[0.0; 3]; 3];
        coef[2][2] = 0.5 * a2 * a2;
        coef[2][1] = a2 * b;
        coef[1][2] = a2 * c;
        coef[2][0] = 0.5 * b * b;
        coef[0][2] = 0.5 * c * c;
        coef[1][1] = 4.0 * a * d - a2 * n - b * c;
        coef[1][0] = 2.0 * e - b * n;
        coef[0][1] = 2.0 * g - c * n;
        coef[0][0] = h - 0.5 * n * n;
        PairPolynomial { c: coef }
    }

    /// Value, gradient and Hessian at `(x, y)`.
    pub fn eval(&self, x: f64, y: f64) -> (f64, [f64; 2], [[f64; 2]; 2]) {
        let px = [1.0, x, x * x];
        let py = [1.0, y, y * y];
        let dpx = [0.0, 1.0, 2.0 * x];
        let dpy = [0.0, 1.0, 2.0 * y];
        let ddp = [0.0, 0.0, 2.0];
        let (mut v, mut gx, mut gy, mut hxx, mut hxy, mut hyy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for i in 0..3 {
            for j in 0..3 {
                let c = self.c[i][j];
                v += c * px[i] * py[j];
                gx += c * dpx[i] * py[j];
                gy += c * px[i] * dpy[j];
                hxx += c * ddp[i] * py[j];
                hxy += c * dpx[i] * dpy[j];
                hyy += c * px[i] * ddp[j];
            }
        }
        (v, [gx, gy], [[hxx, hxy], [hxy, hyy]])
    }

    pub fn value(&self, x: f64, y: f64) -> f64 {
        self.eval(x, y).0
    }
}

/// The three polynomials of Eq. (5): `K_01(x, y)`, `K_02(x, z)`, `K_12(y, z)`.
#[derive(Debug, Clone, Copy)]
pub struct FocalCost {
    pub k: [PairPolynomial; 3],
    /// The paper-frame fundamental matrices the polynomials were built from.
    pub f: [Matrix3<f64>; 3],
}

/// Variables of each pair in Eq. (5): pair 01 uses (x, y), 02 uses (x, z), 12 uses (y, z).
const PAIR_VARS: [(usize, usize); 3] = [(0, 1), (0, 2), (1, 2)];

impl FocalCost {
    pub fn new(f01: &Matrix3<f64>, f02: &Matrix3<f64>, f12: &Matrix3<f64>) -> Self {
        FocalCost {
            k: [
                PairPolynomial::from_fundamental(f01),
                PairPolynomial::from_fundamental(f02),
                PairPolynomial::from_fundamental(f12),
            ],
            f: [*f01, *f02, *f12],
        }
    }

    /// The cost with the pair terms scaled by `weights` (pairs 01, 02, 12). Eq. (5) weighs the
    /// three equally; a zero weight leaves a pair out, which still determines the three focal
    /// lengths when the other two pairs do (each pair's term vanishes at an isolated point).
    pub fn weighted(mut self, weights: [f64; 3]) -> Result<Self> {
        if weights.iter().any(|w| !(w.is_finite() && *w >= 0.0)) || weights.iter().filter(|w| **w > 0.0).count() < 2 {
            return Err(Error::invalid("pair_weights", format!("must be finite, non-negative, two of them positive, got {weights:?}")));
        }
        for (poly, w) in self.k.iter_mut().zip(weights) {
            poly.c.iter_mut().flatten().for_each(|c| *c *= w);
        }
        Ok(self)
    }

    /// Value, gradient and Hessian of `F(x, y, z)` (Eq. 5).
    pub fn eval(&self, v: &Vector3<f64>) -> (f64, Vector3<f64>, Matrix3<f64>) {
        let mut val = 0.0;
        let mut g = Vector3::zeros();
        let mut h = Matrix3::zeros();
        for (poly, &(a, b)) in self.k.iter().zip(PAIR_VARS.iter()) {
            let (pv, pg, ph) = poly.eval(v[a], v[b]);
            val += pv;
            g[a] += pg[0];
            g[b] += pg[1];
            h[(a, a)] += ph[0][0];
            h[(a, b)] += ph[0][1];
            h[(b, a)] += ph[1][0];
            h[(b, b)] += ph[1][1];
        }
        (val, g, h)
    }

    /// Size of the cost's coefficients, the unit of its rounding error.
    fn scale(&self) -> f64 {
        self.k.iter().flat_map(|p| p.c.iter().flatten()).fold(f64::MIN_POSITIVE, |m, c| m.max(c.abs()))
    }

    /// `F(x, x, x)` of Eq. (7) as the coefficients of a quartic in x, lowest degree first.
    fn equal_focal_quartic(&self) -> [f64; 5] {
        let mut q = [0.0; 5];
        for poly in &self.k {
            for (a, row) in poly.c.iter().enumerate() {
                for (b, c) in row.iter().enumerate() {
                    q[a + b] += c;
                }
            }
        }
        q
    }
}

/// Options of the focal-length minimiser.
#[derive(Debug, Clone, Copy)]
pub struct FocalOptions {
    /// Bound on the Newton iterations per start (each may try several damping values).
    pub max_iterations: usize,
    /// Also start from the pairwise closed-form values (see [`minimise_free`]); `false` is the
    /// paper's single start at f = f0.
    pub multi_start: bool,
}

impl Default for FocalOptions {
    fn default() -> Self {
        FocalOptions { max_iterations: 100, multi_start: true }
    }
}

/// Minimum of the focal-length cost, with the diagnostics a caller needs to trust it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FocalSolution {
    /// `x, y, z` of Eq. (3), all > -1.
    pub x: Vector3<f64>,
    /// `f / f0` for the three cameras (Eq. 6).
    pub focal_over_f0: Vector3<f64>,
    /// `F(x, y, z)` at the minimum (0 for consistent fundamental matrices).
    pub cost: f64,
    /// Eigenvalues of the Hessian of Eq. (5) at the minimum, ascending.
    pub hessian_eigenvalues: Vector3<f64>,
    /// Hessian of Eq. (5) at the minimum (used by the projection of Eq. 8).
    pub hessian: Matrix3<f64>,
    /// Largest over smallest Hessian eigenvalue (infinite when singular or indefinite).
    pub condition: f64,
    /// The camera whose variable dominates the weakest Hessian direction.
    pub weakest_camera: usize,
    pub iterations: usize,
    pub converged: bool,
}

/// Distance from x = -1 below which a focal length counts as infinite (f > 1e4 f0).
const BOUNDARY_MARGIN: f64 = 1e-8;

/// Minimises Eq. (5) by Newton's method, safeguarded as a trust region (Levenberg damping of
/// the Hessian) inside the box x, y, z > -1.
///
/// The paper starts once at x = y = z = 0 (f = f0). With `multi_start` (default) the minimiser
/// also starts from the pairwise closed-form (Bougnoux) values where they are real, and keeps
/// the lowest interior minimum: from f = f0 the descent can run into the boundary x = -1 (a
/// valley of the cost) although a real minimum exists elsewhere.
pub fn minimise_free(cost: &FocalCost, opts: &FocalOptions) -> Result<FocalSolution> {
    let zero = std::iter::once(Vector3::zeros());
    // Computed only if the zero start is not already the global minimum.
    let others = std::iter::once_with(|| if opts.multi_start { pairwise_starts(cost) } else { Vec::new() }).flatten();
    let starts = zero.chain(others);
    let mut best: Option<Minimum> = None;
    let mut first_err = None;
    let scale = cost.scale();
    for start in starts {
        match newton(cost, start, opts) {
            Ok(sol) => {
                // F >= 0 inside the box, so a zero (to rounding) is the global minimum.
                let global = sol.cost.abs() <= 1e-14 * scale;
                if best.as_ref().is_none_or(|b| sol.cost < b.cost) {
                    best = Some(sol);
                }
                if global {
                    break;
                }
            }
            Err(e) => {
                first_err.get_or_insert(e);
            }
        }
    }
    match (best, first_err) {
        (Some(b), _) => solution(b.x, b.cost, b.hessian, b.iterations),
        (None, Some(e)) => Err(e),
        (None, None) => Err(Error::NotConverged { stage: "focal-length minimisation (Eq. 5)", iterations: 0 }),
    }
}

/// Starting points from the closed-form two-view values of each pair (those > -1), the
/// missing coordinate filled with the mean of the other pairs' values for that camera.
fn pairwise_starts(cost: &FocalCost) -> Vec<Vector3<f64>> {
    let mut per_pair = Vec::new();
    let mut sum = Vector3::<f64>::zeros();
    let mut count = Vector3::<f64>::zeros();
    for (f, &(a, b)) in cost.f.iter().zip(PAIR_VARS.iter()) {
        if let Ok((xa, xb)) = crate::twoview::bougnoux_x(f) {
            if xa > -1.0 + 1e-6 && xb > -1.0 + 1e-6 && xa < 1e6 && xb < 1e6 {
                per_pair.push((a, b, xa, xb));
                sum[a] += xa;
                sum[b] += xb;
                count[a] += 1.0;
                count[b] += 1.0;
            }
        }
    }
    let mean = Vector3::from_fn(|i, _| if count[i] > 0.0 { sum[i] / count[i] } else { 0.0 });
    let mut starts = vec![mean];
    for (a, b, xa, xb) in per_pair {
        let mut s = mean;
        s[a] = xa;
        s[b] = xb;
        starts.push(s);
    }
    starts
}

/// Trust-region Newton from `start`.
fn newton(cost: &FocalCost, start: Vector3<f64>, opts: &FocalOptions) -> Result<Minimum> {
    let mut x = start;
    let (mut val, mut g, mut h) = cost.eval(&x);
    let scale = cost.scale();
    let mut mu = 0.0_f64;
    let mut converged = false;
    let mut iterations = 0;
    let mut blocked_by_boundary: Option<usize> = None;
    while iterations < opts.max_iterations {
        iterations += 1;
        if g.amax() <= 1e-15 * scale {
            converged = true;
            break;
        }
        let mut accepted = None;
        for _ in 0..60 {
            // Levenberg damping: the smallest shift >= mu that makes H + shift I positive definite.
            let mut shift = mu;
            let factor = loop {
                if let Some(ch) = (h + Matrix3::identity() * shift).cholesky() {
                    break Some(ch);
                }
                shift = if shift == 0.0 { 1e-12 * scale } else { shift * 4.0 };
                if shift > 1e12 * scale {
                    break None;
                }
            };
            let Some(factor) = factor else { break };
            let step = -factor.solve(&g);
            let cand = x + step;
            if let Some(cam) = (0..3).find(|&i| cand[i] <= -1.0 + BOUNDARY_MARGIN) {
                blocked_by_boundary = Some(cam);
                mu = (shift * 4.0).max(1e-6 * scale);
                continue;
            }
            let predicted = -(g.dot(&step) + 0.5 * step.dot(&(h * step)));
            let (cv, cg, ch) = cost.eval(&cand);
            let actual = val - cv;
            // Near the minimum the predicted decrease falls below the rounding of the cost, so
            // there a step is judged by the gradient instead (Newton converges on g, not on F).
            let at_rounding = predicted.abs() <= 1e-13 * scale;
            let decreases = actual >= 0.25 * predicted || (at_rounding && cg.norm() < g.norm());
            if cv.is_finite() && decreases {
                accepted = Some((cand, cv, cg, ch, step, shift));
                break;
            }
            mu = (shift * 4.0).max(1e-8 * scale);
        }
        let Some((cand, cv, cg, ch, step, shift)) = accepted else { break };
        blocked_by_boundary = None;
        x = cand;
        val = cv;
        g = cg;
        h = ch;
        mu = if mu < 1e-10 * scale { 0.0 } else { mu / 4.0 };
        // A short step only means convergence when it is the undamped Newton step.
        if shift == 0.0 && step.amax() <= 1e-12 * (1.0 + x.amax()) {
            converged = true;
            break;
        }
    }
    if let Some(cam) = blocked_by_boundary {
        return Err(Error::ImaginaryFocalLength { camera: cam, x: f64::NEG_INFINITY });
    }
    if !converged {
        // Creeping towards x = -1 with the cost still decreasing there: f -> infinity.
        if let Some(cam) = (0..3).find(|&i| x[i] + 1.0 < 1e-3 && g[i] > 0.0) {
            return Err(Error::ImaginaryFocalLength { camera: cam, x: x[cam] });
        }
        return Err(Error::NotConverged { stage: "focal-length minimisation (Eq. 5)", iterations });
    }
    focal_over_f0(&x)?;
    Ok(Minimum { x, cost: val, hessian: h, iterations })
}

/// A converged interior minimum, before its diagnostics are computed.
struct Minimum {
    x: Vector3<f64>,
    cost: f64,
    hessian: Matrix3<f64>,
    iterations: usize,
}

/// Builds the solution and its diagnostics; fails if any x lies at or below -1 (Eq. 6).
fn solution(x: Vector3<f64>, cost: f64, h: Matrix3<f64>, iterations: usize) -> Result<FocalSolution> {
    let focal_over_f0 = focal_over_f0(&x)?;
    let eig = SymmetricEigen::new(h);
    let mut ev: Vec<(f64, usize)> = eig.eigenvalues.iter().copied().zip(0..3).collect();
    ev.sort_by(|a, b| a.0.total_cmp(&b.0));
    let hessian_eigenvalues = Vector3::new(ev[0].0, ev[1].0, ev[2].0);
    let condition = if ev[0].0 > 0.0 { ev[2].0 / ev[0].0 } else { f64::INFINITY };
    let weakest_camera = eig.eigenvectors.column(ev[0].1).iamax();
    Ok(FocalSolution {
        x,
        focal_over_f0,
        cost,
        hessian_eigenvalues,
        hessian: h,
        condition,
        weakest_camera,
        iterations,
        converged: true,
    })
}

/// Eq. (6): `f / f0 = 1 / sqrt(1 + x)`; an imaginary focal length is an error naming the camera.
pub fn focal_over_f0(x: &Vector3<f64>) -> Result<Vector3<f64>> {
    let mut out = Vector3::zeros();
    for i in 0..3 {
        if !(x[i] > -1.0 + BOUNDARY_MARGIN) {
            return Err(Error::ImaginaryFocalLength { camera: i, x: x[i] });
        }
        out[i] = 1.0 / (1.0 + x[i]).sqrt();
    }
    Ok(out)
}

/// Known focal lengths (`f / f0` per camera, e.g. from a calibration): no minimisation; the cost
/// of Eq. (5) and its Hessian there are the diagnostics of how well the F's agree with them.
pub fn known(cost: &FocalCost, focal_over_f0: &Vector3<f64>) -> Result<FocalSolution> {
    if focal_over_f0.iter().any(|f| !(f.is_finite() && *f > 0.0)) {
        return Err(Error::invalid("focal_lengths", format!("must be finite and positive, got {:?}", focal_over_f0.as_slice())));
    }
    let x = focal_over_f0.map(|f| 1.0 / (f * f) - 1.0);
    let (val, _, h) = cost.eval(&x);
    solution(x, val, h, 0)
}

/// Equal focal lengths by minimising `F(x, x, x)` of Eq. (7) in one variable.
///
/// `F(x, x, x)` is a quartic, so its minimum over x > -1 is found exactly among the real roots
/// of its cubic derivative instead of by Newton iterations.
pub fn minimise_equal(cost: &FocalCost) -> Result<FocalSolution> {
    let q = cost.equal_focal_quartic();
    let deriv = [q[1], 2.0 * q[2], 3.0 * q[3], 4.0 * q[4]];
    let quartic = |x: f64| q[0] + x * (q[1] + x * (q[2] + x * (q[3] + x * q[4])));
    let mut best: Option<(f64, f64)> = None;
    for r in real_cubic_roots(&deriv) {
        let second = 2.0 * q[2] + 6.0 * q[3] * r + 12.0 * q[4] * r * r;
        if r > -1.0 + BOUNDARY_MARGIN && second >= 0.0 {
            let v = quartic(r);
            if best.is_none_or(|(_, bv)| v < bv) {
                best = Some((r, v));
            }
        }
    }
    // The quartic may decrease all the way to the boundary x = -1 (no interior minimum there).
    let boundary = quartic(-1.0 + BOUNDARY_MARGIN);
    match best {
        Some((r, v)) if v <= boundary => {
            let x = Vector3::new(r, r, r);
            let (val, _, h) = cost.eval(&x);
            solution(x, val, h, 1)
        }
        _ => Err(Error::ImaginaryFocalLength { camera: 0, x: f64::NEG_INFINITY }),
    }
}

/// Equal focal lengths by projecting the free minimum onto x = y = z with the quadratic model
/// of Eq. (5) at that minimum (Eq. 8): `x = (1^T H x) / (1^T H 1)`.
pub fn project_equal(cost: &FocalCost, free: &FocalSolution) -> Result<FocalSolution> {
    let ones = Vector3::repeat(1.0);
    let denom = ones.dot(&(free.hessian * ones));
    if !(denom > 0.0) {
        return Err(Error::degenerate(
            "the Hessian of Eq. (5) is not positive along x = y = z: the equal-focal projection \
             of Eq. (8) is undefined",
        ));
    }
    let xbar = ones.dot(&(free.hessian * free.x)) / denom;
    let x = Vector3::repeat(xbar);
    let (val, _, h) = cost.eval(&x);
    solution(x, val, h, free.iterations)
}

/// Real roots of `c0 + c1 x + c2 x^2 + c3 x^3` (degrees may vanish).
pub(crate) fn real_cubic_roots(c: &[f64; 4]) -> Vec<f64> {
    let scale = c.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if scale == 0.0 {
        return vec![];
    }
    let [c0, c1, c2, c3] = c.map(|v| v / scale);
    if c3.abs() < 1e-14 {
        if c2.abs() < 1e-14 {
            return if c1.abs() < 1e-14 { vec![] } else { vec![-c0 / c1] };
        }
        let disc = c1 * c1 - 4.0 * c2 * c0;
        if disc < 0.0 {
            return vec![];
        }
        let s = disc.sqrt();
        return vec![(-c1 + s) / (2.0 * c2), (-c1 - s) / (2.0 * c2)];
    }
    // Depressed cubic t^3 + p t + q with x = t - b/3.
    let (b, cc, d) = (c2 / c3, c1 / c3, c0 / c3);
    let p = cc - b * b / 3.0;
    let q = 2.0 * b * b * b / 27.0 - b * cc / 3.0 + d;
    let disc = q * q / 4.0 + p * p * p / 27.0;
    let mut roots = if disc > 0.0 {
        let s = disc.sqrt();
        vec![(-q / 2.0 + s).cbrt() + (-q / 2.0 - s).cbrt()]
    } else {
        let r = (-p / 3.0).max(0.0).sqrt();
        let arg = if r == 0.0 { 0.0 } else { (3.0 * q / (2.0 * p * r)).clamp(-1.0, 1.0) };
        let phi = arg.acos() / 3.0;
        (0..3).map(|k| 2.0 * r * (phi - 2.0 * std::f64::consts::PI * k as f64 / 3.0).cos()).collect()
    };
    // One Newton polish per root against cancellation in the closed form.
    for t in roots.iter_mut() {
        let mut x = *t - b / 3.0;
        let fx = d + x * (cc + x * (b + x));
        let dfx = cc + x * (2.0 * b + 3.0 * x);
        if dfx != 0.0 {
            x -= fx / dfx;
        }
        *t = x;
    }
    roots
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cubic_roots_are_roots() {
        let c = [6.0, -11.0, 6.0, -1.0]; // -(x-1)(x-2)(x-3)
        let mut r = real_cubic_roots(&c);
        r.sort_by(f64::total_cmp);
        assert_eq!(r.len(), 3);
        for (a, b) in r.iter().zip([1.0, 2.0, 3.0]) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        let r = real_cubic_roots(&[1.0, 0.0, 0.0, 1.0]); // x^3 + 1
        assert_eq!(r.len(), 1);
        assert!((r[0] + 1.0).abs() < 1e-12);
    }
}
