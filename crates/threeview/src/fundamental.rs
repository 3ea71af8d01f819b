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
use crate::geometry::rotation_exp;
use crate::lm;
use crate::sampson::sampson;
use nalgebra::{Matrix3, SMatrix, Vector3, U7};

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

/// Both images' points translated to their centroids and scaled by one common factor `s`, which
/// keeps the noise isotropic and equal in both images (the ML and Sampson criteria are
/// preserved), homogeneous, with the transforms and their inverses.
struct CommonFrame {
    ti: Matrix3<f64>,
    tj: Matrix3<f64>,
    ti_inv: Matrix3<f64>,
    tj_inv: Matrix3<f64>,
    s: f64,
    xs: Vec<Vector3<f64>>,
    xps: Vec<Vector3<f64>>,
}

fn common_frame(points_i: &[[f64; 2]], points_j: &[[f64; 2]]) -> CommonFrame {
    let n = points_i.len();
    let centroid = |p: &[[f64; 2]]| p.iter().fold((0.0, 0.0), |(a, b), q| (a + q[0] / n as f64, b + q[1] / n as f64));
    let (ci, cj) = (centroid(points_i), centroid(points_j));
    let spread = points_i
        .iter()
        .map(|p| (p[0] - ci.0).powi(2) + (p[1] - ci.1).powi(2))
        .chain(points_j.iter().map(|p| (p[0] - cj.0).powi(2) + (p[1] - cj.1).powi(2)))
        .sum::<f64>()
        / (2 * n) as f64;
    let s = spread.sqrt().max(f64::MIN_POSITIVE);
    let ti = Matrix3::new(1.0 / s, 0.0, -ci.0 / s, 0.0, 1.0 / s, -ci.1 / s, 0.0, 0.0, 1.0);
    let tj = Matrix3::new(1.0 / s, 0.0, -cj.0 / s, 0.0, 1.0 / s, -cj.1 / s, 0.0, 0.0, 1.0);
    let xs = points_i.iter().map(|p| ti * Vector3::new(p[0], p[1], 1.0)).collect();
    let xps = points_j.iter().map(|p| tj * Vector3::new(p[0], p[1], 1.0)).collect();
    let ti_inv = ti.try_inverse().unwrap_or_else(Matrix3::identity);
    let tj_inv = tj.try_inverse().unwrap_or_else(Matrix3::identity);
    CommonFrame { ti, tj, ti_inv, tj_inv, s, xs, xps }
}

/// Options of [`optimal_fundamental`].
#[derive(Debug, Clone, Copy)]
pub struct OptimalOptions {
    /// Bound on the EFNS iterations per outer (correction) iteration.
    pub max_efns_iterations: usize,
    /// Bound on the outer iterations that replace the data by their optimal corrections
    /// (Sampson error -> reprojection error).
    pub max_outer_iterations: usize,
}

impl Default for OptimalOptions {
    fn default() -> Self {
        OptimalOptions { max_efns_iterations: 100, max_outer_iterations: 30 }
    }
}

/// The maximum-likelihood F and how it was reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimalFundamental {
    /// `x_j^T F x_i = 0`, unit Frobenius norm, rank 2.
    pub f: Matrix3<f64>,
    /// RMS over the matches of the reprojection error per image point (pixels): the distance of
    /// each observation to its optimally corrected position, `sqrt(E / (2N))`.
    pub rms_px: f64,
    /// EFNS iterations summed over the outer iterations.
    pub efns_iterations: usize,
    pub outer_iterations: usize,
    pub converged: bool,
    /// EFNS did not converge and the result is the Levenberg-Marquardt minimum of the Sampson
    /// error over a rank-2 parametrisation, started from the best iterate so far.
    pub fallback: bool,
}

type V9 = SMatrix<f64, 9, 1>;
type M9 = SMatrix<f64, 9, 9>;

/// `vec(F)` row-major <-> F.
fn vec9(f: &Matrix3<f64>) -> V9 {
    V9::from_fn(|k, _| f[(k / 3, k % 3)])
}
fn mat9(t: &V9) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| t[3 * r + c])
}

/// Gradient of det F with respect to vec(F): the cofactor matrix (rank constraint of EFNS).
fn cofactor9(f: &Matrix3<f64>) -> V9 {
    let c = |r0: usize, r1: usize, c0: usize, c1: usize| f[(r0, c0)] * f[(r1, c1)] - f[(r0, c1)] * f[(r1, c0)];
    V9::from_column_slice(&[
        c(1, 2, 1, 2),
        -c(1, 2, 0, 2),
        c(1, 2, 0, 1),
        -c(0, 2, 1, 2),
        c(0, 2, 0, 2),
        -c(0, 2, 0, 1),
        c(0, 1, 1, 2),
        -c(0, 1, 0, 2),
        c(0, 1, 0, 1),
    ])
}

/// One datum of Kanatani's formulation: `xi = x (x) x'` (so `(xi, theta) = x^T F x'`) and the
/// four columns `g_k = d xi / d(u, v, u', v')` whose outer products sum to `V0[xi]`.
/// `V0[xi]` is `sum_k g_k g_k^T` with `g_1 = e1 (x) x'`, `g_2 = e2 (x) x'`, `g_3 = x (x) e1`,
/// `g_4 = x (x) e2`; it is kept implicitly through x and x'.
struct Datum {
    xi: V9,
    x: Vector3<f64>,
    xp: Vector3<f64>,
}

/// Extended FNS (Kanatani & Sugaya, "Extended FNS for constrained parameter estimation",
/// 2007; "Compact fundamental matrix computation", IPSJ TCVA 2, 2010): minimises
/// `J = sum (xi, theta)^2 / (theta, V0[xi] theta)` subject to `det F = 0`, |theta| = 1, from a
/// rank-2 start, until theta moves by less than `tolerance`. Returns theta and the
/// iterations, or `None` if it did not converge.
fn efns(data: &[Datum], start: &V9, max_iterations: usize, tolerance: f64) -> Option<(V9, usize)> {
    let mut theta = start.normalize();
    for it in 1..=max_iterations {
        // X = M - L with M = sum w xi xi^T and L = sum w^2 e^2 V0[xi]. V0's four columns are
        // sparse (x' in the first two row-blocks, x strided), so L is assembled from two 3x3
        // sums: A = sum c x' x'^T on the blocks (0,0) and (1,1), and B = sum c x x^T as
        // B (x) diag(1, 1, 0).
        let mut m = M9::zeros();
        let (mut la, mut lb) = (Matrix3::<f64>::zeros(), Matrix3::<f64>::zeros());
        let f = mat9(&theta);
        for d in data {
            let (x, xp) = (&d.x, &d.xp);
            let fxp = f * xp;
            let ftx = f.transpose() * x;
            let v = fxp.x * fxp.x + fxp.y * fxp.y + ftx.x * ftx.x + ftx.y * ftx.y;
            if !(v > 0.0) {
                continue;
            }
            let w = 1.0 / v;
            let e = d.xi.dot(&theta);
            m.syger(w, &d.xi, &d.xi, 1.0);
            let c = w * w * e * e;
            la += xp * xp.transpose() * c;
            lb += x * x.transpose() * c;
        }
        fill_upper(&mut m);
        for r in 0..9 {
            for col in 0..9 {
                let (br, bc, ir, ic) = (r / 3, col / 3, r % 3, col % 3);
                let mut l = 0.0;
                if br == bc && br < 2 {
                    l += la[(ir, ic)];
                }
                if ir == ic && ir < 2 {
                    l += lb[(br, bc)];
                }
                m[(r, col)] -= l;
            }
        }
        let tdag = cofactor9(&f);
        let p = if tdag.norm() > 0.0 {
            let u = tdag.normalize();
            M9::identity() - u * u.transpose()
        } else {
            M9::identity()
        };
        let y = p * m * p;
        let eig = y.symmetric_eigen();
        let mut order: [usize; 9] = std::array::from_fn(|i| i);
        order.sort_by(|&a, &b| eig.eigenvalues[a].abs().total_cmp(&eig.eigenvalues[b].abs()));
        let (v1, v2) = (eig.eigenvectors.column(order[0]), eig.eigenvectors.column(order[1]));
        let hat = v1 * v1.dot(&theta) + v2 * v2.dot(&theta);
        let new = p * hat;
        let n = new.norm();
        if !(n > 0.0 && n.is_finite()) {
            return None;
        }
        let mut new = new / n;
        if new.dot(&theta) < 0.0 {
            new = -new;
        }
        let step = (new - theta).norm();
        if step < tolerance {
            // Enforce the rank exactly (the iteration keeps it only to first order).
            return Some((enforce_rank2(&new), it));
        }
        // The paper's averaged step N[theta + theta'] (the full step can oscillate).
        theta = (theta + new).normalize();
    }
    None
}

/// Copies the lower triangle (the part `syger` writes) into the upper one.
fn fill_upper(m: &mut M9) {
    for r in 0..9 {
        for c in 0..r {
            m[(c, r)] = m[(r, c)];
        }
    }
}

fn enforce_rank2(theta: &V9) -> V9 {
    let f = mat9(theta);
    let svd = f.svd_unordered(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else { return *theta };
    let k = svd.singular_values.imin();
    let f = f - u.column(k) * vt.row(k) * svd.singular_values[k];
    vec9(&f).normalize()
}

/// Maximum-likelihood fundamental matrix of inlier matches (minimum reprojection error under
/// the rank constraint, isotropic Gaussian noise): EFNS on the Sampson error, then the data are
/// replaced by their optimal corrections (first-order extrapolated) and EFNS repeated until the
/// reprojection error stops decreasing (Kanatani & Sugaya 2010, Sec. "maximum likelihood").
/// Started from the normalised 8-point solution. OpenCV convention in and out.
///
/// Both images are translated to their centroids and scaled by one common factor, which
/// preserves the ML criterion (the noise stays isotropic and equal in both images).
pub fn optimal_fundamental(points_i: &[[f64; 2]], points_j: &[[f64; 2]], opts: &OptimalOptions) -> Result<OptimalFundamental> {
    let initial = eight_point(points_i, points_j)?;
    let n = points_i.len();
    let CommonFrame { ti, tj, ti_inv, tj_inv, s, xs, xps } = common_frame(points_i, points_j);
    // Paper orientation: (x_i, F x_j) = 0, i.e. F_paper = F_cv^T in the normalised frame.
    let mut theta = vec9(&(ti_inv.transpose() * initial.transpose() * tj_inv)).normalize();

    let mut xh = xs.clone();
    let mut xph = xps.clone();
    let (mut efns_total, mut outer, mut converged) = (0, 0, false);
    // The data change between outer iterations, so EFNS is solved only as finely as the last
    // outer step moved F (down to 1e-12 at the end).
    let mut tolerance = 1e-6;
    while outer < opts.max_outer_iterations {
        outer += 1;
        // xi* = xi(x^) + the first-order term in x~ = x - x^ (the observed data at the start).
        let data: Vec<Datum> = (0..n)
            .map(|a| {
                let (xt, xpt) = (xs[a] - xh[a], xps[a] - xph[a]);
                let kron = |u: &Vector3<f64>, v: &Vector3<f64>| V9::from_fn(|k, _| u[k / 3] * v[k % 3]);
                let star = kron(&xh[a], &xph[a]) + kron(&xt, &xph[a]) + kron(&xh[a], &xpt);
                Datum { xi: star, x: xh[a], xp: xph[a] }
            })
            .collect();
        let Some((t, its)) = efns(&data, &theta, opts.max_efns_iterations, tolerance) else { break };
        efns_total += its;
        let moved = (t - theta).norm().min((t + theta).norm());
        theta = t;
        tolerance = (moved * 1e-3).clamp(1e-12, 1e-6);
        // Correction of every match for the new F: one first-order step from x^, whose fixed
        // point is the optimal correction (the Lagrange conditions of the exact problem).
        let fm = mat9(&theta);
        for (a, d) in data.iter().enumerate() {
            let (fxp, ftx) = (fm * d.xp, fm.transpose() * d.x);
            let gt = [fxp.x, fxp.y, ftx.x, ftx.y];
            let v = gt.iter().map(|q| q * q).sum::<f64>();
            let lam = if v > 0.0 { d.xi.dot(&theta) / v } else { 0.0 };
            xh[a] = xs[a] - Vector3::new(lam * gt[0], lam * gt[1], 0.0);
            xph[a] = xps[a] - Vector3::new(lam * gt[2], lam * gt[3], 0.0);
        }
        // The reprojection error is stationary at the optimum, so convergence is judged on F.
        if moved < 1e-10 && tolerance <= 1e-12 {
            converged = true;
            break;
        }
    }
    let mut fallback = false;
    // A rank-1 iterate (seen on nearly planar scenes) is no fundamental matrix either.
    let sv = mat9(&theta).singular_values();
    let rank_deficient = !(sv.max() > 0.0) || sv.iter().filter(|&&v| v > 1e-8 * sv.max()).count() < 2;
    if rank_deficient {
        converged = false;
        theta = vec9(&(ti_inv.transpose() * initial.transpose() * tj_inv)).normalize();
    }
    if !converged {
        theta = sampson_lm(&xs, &xps, &theta, None).ok_or(Error::NotConverged {
            stage: "EFNS fundamental matrix and its Levenberg-Marquardt fallback",
            iterations: efns_total,
        })?;
        fallback = true;
    }
    // Reprojection error of the final F by the iterated optimal correction.
    let fp = mat9(&theta);
    let mut e = 0.0;
    for (x, xp) in xs.iter().zip(&xps) {
        let c = crate::correction::correct_two_view(&fp, &[*x, *xp]);
        e += (c.x[0] - x).norm_squared() + (c.x[1] - xp).norm_squared();
    }
    let best = (theta, e);
    let fp = mat9(&best.0);
    let f = tj.transpose() * fp.transpose() * ti;
    let f = f / f.norm();
    Ok(OptimalFundamental {
        f,
        rms_px: (best.1 / (2 * n) as f64).sqrt() * s,
        efns_iterations: efns_total,
        outer_iterations: outer,
        converged: converged || fallback,
        fallback,
    })
}

/// Per match, the Jacobians (2x2, row-major) of image i's and image j's points with respect to
/// the observed pixels they were computed from (an undistortion's), so that the Sampson error
/// is measured where the noise is.
pub type PointJacobians<'a> = (&'a [[[f64; 2]; 2]], &'a [[[f64; 2]; 2]]);

/// The rank-2 F (OpenCV convention, unit norm) that minimises the Sampson error of the matches,
/// by Levenberg-Marquardt (the fallback of [`optimal_fundamental`]) started from `start` (a rank-2 F of the same
/// matches): the fit of a family of nearby problems, each started from its neighbour's answer,
/// that changes continuously with them (the lens profile of `distortion`). With `jacobians` the
/// error is the observations' (the gradient taken through them). Errors: too few matches (8),
/// points that are not finite, a start that is not a finite nonzero matrix, or Jacobians not one
/// per point.
pub fn sampson_fundamental(
    points_i: &[[f64; 2]],
    points_j: &[[f64; 2]],
    start: &Matrix3<f64>,
    jacobians: Option<PointJacobians<'_>>,
) -> Result<Matrix3<f64>> {
    if points_i.len() != points_j.len() || points_i.len() < 8 {
        return Err(Error::TooFewMatches { pair: (0, 1), got: points_i.len().min(points_j.len()), needed: 8 });
    }
    crate::frame::check_points(points_i, "points_i")?;
    crate::frame::check_points(points_j, "points_j")?;
    let CommonFrame { ti, tj, ti_inv, tj_inv, xs, xps, .. } = common_frame(points_i, points_j);
    // The paper's orientation in the normalised frame, as optimal_fundamental's.
    let start = ti_inv.transpose() * start.transpose() * tj_inv;
    if !(start.iter().all(|v| v.is_finite()) && start.norm() > 0.0) {
        return Err(Error::invalid("start", "is not a finite nonzero matrix"));
    }
    if jacobians.is_some_and(|(ji, jj)| ji.len() != points_i.len() || jj.len() != points_j.len()) {
        return Err(Error::invalid("jacobians", "need one per point"));
    }
    let theta = sampson_lm(&xs, &xps, &vec9(&start).normalize(), jacobians)
        .ok_or(Error::NotConverged { stage: "Sampson fundamental matrix", iterations: 0 })?;
    let f = tj.transpose() * mat9(&theta).transpose() * ti;
    Ok(f / f.norm())
}

/// A rank-2 F as `U diag(1, s, 0) V^T` (U, V rotations) and its Sampson residuals.
#[derive(Clone)]
struct RankTwo {
    u: Matrix3<f64>,
    vt: Matrix3<f64>,
    s2: f64,
    residuals: Vec<f64>,
}

/// The Sampson fit of [`sampson_lm`]: the normalised matches in the paper's orientation.
struct SampsonFit<'a> {
    xs: &'a [Vector3<f64>],
    xps: &'a [Vector3<f64>],
    /// Each match's [`PointJacobians`], None: the points are the observations.
    jacobians: Option<PointJacobians<'a>>,
}

impl SampsonFit<'_> {
    fn build(u: &Matrix3<f64>, vt: &Matrix3<f64>, s2: f64) -> Matrix3<f64> {
        u * Matrix3::from_diagonal(&Vector3::new(1.0, s2, 0.0)) * vt
    }

    /// `U exp([d0..2]x)`, `exp([d3..5]x) V^T`, `s + d6` with its residuals.
    fn rank_two(&self, u: Matrix3<f64>, vt: Matrix3<f64>, s2: f64) -> RankTwo {
        // Paper orientation `x^T F x' = 0`: the match (x', x) of `b^T F a`. A match where the
        // error is undefined (at both epipoles) has no residual: it neither pulls nor blocks a step.
        let f = Self::build(&u, &vt, s2);
        let residuals = self
            .xs
            .iter()
            .zip(self.xps)
            .enumerate()
            .map(|(k, (x, xp))| match (sampson(&f, xp, x), self.jacobians) {
                (None, _) => 0.0,
                (Some(s), None) => s.error(),
                // The match (x', x) of image j, then image i.
                (Some(s), Some((ji, jj))) => s.error_through(&jj[k], &ji[k]).unwrap_or(0.0),
            })
            .collect();
        RankTwo { u, vt, s2, residuals }
    }

    fn perturbed(&self, p: &RankTwo, d: &[f64; 7]) -> RankTwo {
        let u = p.u * rotation_exp(&Vector3::new(d[0], d[1], d[2]));
        let vt = rotation_exp(&Vector3::new(d[3], d[4], d[5])) * p.vt;
        self.rank_two(u, vt, p.s2 + d[6])
    }
}

impl lm::Problem<U7> for SampsonFit<'_> {
    type Params = RankTwo;

    fn cost(&self, p: &RankTwo) -> f64 {
        p.residuals.iter().map(|v| v * v).sum::<f64>()
    }

    /// Forward differences of step 1e-7 in each of the 7 parameters.
    fn normal_equations(&self, p: &RankTwo) -> (SMatrix<f64, 7, 7>, SMatrix<f64, 7, 1>) {
        let h = 1e-7;
        let mut jtj = SMatrix::<f64, 7, 7>::zeros();
        let mut jtr = SMatrix::<f64, 7, 1>::zeros();
        let cols: Vec<Vec<f64>> = (0..7)
            .map(|k| {
                let mut d = [0.0; 7];
                d[k] = h;
                self.perturbed(p, &d).residuals.iter().zip(&p.residuals).map(|(a, b)| (a - b) / h).collect()
            })
            .collect();
        for a in 0..7 {
            jtr[a] = cols[a].iter().zip(&p.residuals).map(|(j, q)| j * q).sum();
            for b in 0..=a {
                let v: f64 = cols[a].iter().zip(&cols[b]).map(|(p, q)| p * q).sum();
                jtj[(a, b)] = v;
                jtj[(b, a)] = v;
            }
        }
        (jtj, jtr)
    }

    fn step(&self, p: &RankTwo, delta: &SMatrix<f64, 7, 1>) -> RankTwo {
        self.perturbed(p, &std::array::from_fn(|k| delta[k]))
    }

    /// A step that lowers the cost by at most 1e-12 of it ends the fit.
    fn converged(&self, step: &lm::Accepted<'_, RankTwo, U7>) -> bool {
        step.costs.is_none_or(|(old, new)| !((old - new) / old.max(1e-300) > 1e-12))
    }
}

/// Levenberg-Marquardt on the Sampson residuals `x^T F x' / |grad|` over `F = U diag(1, s, 0)
/// V^T` (U, V rotations updated by exp, 7 parameters, rank 2 by construction), numeric
/// Jacobian; Marquardt's damping `H_kk (1 + mu) + 1e-15` from 1e-3, times 0.3 after an
/// accepted step, times 10 after a rejected one, 20 tries per iteration. The fallback of
/// [`optimal_fundamental`].
fn sampson_lm(xs: &[Vector3<f64>], xps: &[Vector3<f64>], start: &V9, jacobians: Option<PointJacobians<'_>>) -> Option<V9> {
    let svd = mat9(start).svd(true, true);
    let (mut u, mut vt) = (svd.u?, svd.v_t?);
    let sv = svd.singular_values;
    if !(sv[0] > 0.0) {
        return None;
    }
    // Proper rotations (F's sign is free).
    if u.determinant() < 0.0 {
        u = -u;
    }
    if vt.determinant() < 0.0 {
        vt = -vt;
    }
    let problem = SampsonFit { xs, xps, jacobians };
    let schedule = lm::Schedule { initial: 1e-3, decrease: 0.3, min: 1e-12, increase: 10.0, max: f64::INFINITY, max_tries: 20 };
    let options = lm::Options { max_iterations: 200, method: lm::Method::Marquardt { damping: lm::Damping::Multiplied { epsilon: 1e-15 }, schedule } };
    let fit = lm::minimise(&problem, problem.rank_two(u, vt, sv[1] / sv[0]), &options).params;
    let f = SampsonFit::build(&fit.u, &fit.vt, fit.s2);
    f.iter().all(|v| v.is_finite()).then(|| vec9(&f).normalize())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_match_at_both_epipoles_has_no_residual_in_the_sampson_fallback() {
        // F = diag(1, 0.5, 0): both epipoles at (0, 0, 1).
        let (xs, xps) = ([Vector3::z(), Vector3::new(0.3, -0.2, 1.0)], [Vector3::z(), Vector3::new(-0.1, 0.4, 1.0)]);
        let fit = SampsonFit { xs: &xs, xps: &xps, jacobians: None };
        let p = fit.rank_two(Matrix3::identity(), Matrix3::identity(), 0.5);
        assert_eq!(p.residuals[0], 0.0);
        assert!(p.residuals[1].abs() > 0.01, "{:?}", p.residuals);
        assert_eq!(lm::Problem::cost(&fit, &p), p.residuals[1] * p.residuals[1]);
    }
}
