//! Translations and rotations of the three cameras (paper Secs. 4-7, Eqs. 9-20).
//!
//! Paper frame: camera 0 is the world; `t1`, `t2` are the centres of cameras 1 and 2 and
//! `R1`, `R2` their axes (columns) in that frame; `E_ij ~ t x R` of Eq. (10).
//!
//! The paper alternates (Sec. 7): translations from the smallest eigenvector of the 6x6 G of
//! Eq. (14) with R1 fixed, then rotations maximising J of Eq. (16) with the translations fixed.
//! Both halves are closed-form, so one sweep is the map `R1 -> R1'`: t = eig(G(R1)),
//! `t12 = R1^T (t2 - t1)` (Eq. 11), R2 from the SVD of `K02 + R1 K12`, R1 from the SVD of
//! `K01 + R2 K12^T` (Eqs. 19, 20). Its fixed points are exactly those of the paper's nested
//! loops (at a fixed point R1 and R2 are coordinate-wise maximisers of J for the current t, and
//! t is the eigenvector of G(R1)). The sweep converges only linearly on noisy data, so it is
//! accelerated by Anderson mixing on the 3-vector `log(R1_ref^T R1)`; the unaccelerated sweep
//! is kept (`accelerate = false`) and the tests check that both reach the same fixed point.
//!
//! Signs (Sec. 6). The sign of each E_ij is unknown. `SignRule::Paper` follows the paper:
//! Eq. (12) makes each t compatible with its E, Rule 1 fixes t2 against t1 with the triangle,
//! Rule 2 fixes K12, and the remaining mirror (the sign of E01) is resolved at the end by the
//! depth of the pair-01 matches (the role of Eq. 28). Rule 1 compares two norms that both
//! vanish when the camera centres are collinear, so it fails there. `SignRule::Cheirality`
//! (default) fixes the sign of each E_ij from that pair's own matches (points in front of both
//! cameras of the pair, the two-view rule of Sec. 6), which needs no triangle and so holds for
//! collinear centres too; Rules 1 and 2 are then implied.
//!
//! The eigenvector of G has an arbitrary overall sign; the paper's step (6) flips it when both
//! `(t1, t1_prev)` and `(t2, t2_prev)` are negative and says nothing when only one is. Here the
//! whole 6-vector is aligned with its predecessor (`(t1,t1_prev) + (t2,t2_prev) >= 0`), since
//! the sign is one sign of the 6-vector, not two; a pair of dot products of opposite sign
//! afterwards means that G no longer separates the two baselines (near-collinear centres: its
//! two smallest eigenvalues meet) and is reported in [`Motion::baseline_conflict`].
//!
//! When does it fail: collinear camera centres make G's null space two-dimensional, so the
//! ratio |t2|/|t1| is not determined by the fundamental matrices (see
//! [`Motion::g_eigenvalues`]); pure rotation (t = 0) leaves no translation at all.

use crate::error::{Error, Result};
use crate::geometry::{cross_matrix, rotation_maximising_trace, rotation_maximising_trace_from, smallest_eigenvector};
use crate::twoview::{pair_motion, triple_product_sign, MIN_SIGN_MARGIN, MIN_SIGN_MATCHES};
use crate::views::PAIRS;
use nalgebra::{Cholesky, Matrix3, Matrix6, SymmetricEigen, Vector3, Vector6};

/// How the signs of the essential matrices are resolved (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SignRule {
    /// Eq. (12), Rules 1 and 2 of Sec. 6, mirror by the depth of the pair-01 matches.
    Paper,
    /// Each pair's sign from its own matches being in front of both of its cameras.
    #[default]
    Cheirality,
}

#[derive(Debug, Clone, Copy)]
pub struct MotionOptions {
    pub sign_rule: SignRule,
    /// Anderson acceleration of the alternation (same fixed point, far fewer sweeps).
    pub accelerate: bool,
    pub max_iterations: usize,
    /// Stop when R1 moves by less than this angle (radians) in one sweep.
    pub tolerance: f64,
    /// Weights of the pairs (01, 02, 12) in G (Eq. 14) and J (Eq. 16); the paper's are all 1.
    /// Each must be positive: without a pair the ratio |t2|/|t1| is not determined.
    pub pair_weights: [f64; 3],
}

impl Default for MotionOptions {
    fn default() -> Self {
        MotionOptions { sign_rule: SignRule::Cheirality, accelerate: true, max_iterations: 200, tolerance: 1e-13, pair_weights: [1.0; 3] }
    }
}

/// Matched image vectors of one pair in the paper's frame with the computed focal lengths
/// (`(x/f, y/f, 1)` from the principal point), as Eq. (12) uses them.
#[derive(Debug, Clone, Copy)]
pub struct PairPoints<'a> {
    pub xi: &'a [Vector3<f64>],
    pub xj: &'a [Vector3<f64>],
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    pub r1: Matrix3<f64>,
    pub r2: Matrix3<f64>,
    /// Centres of cameras 1 and 2, scaled so that `|t1|^2 + |t2|^2 = 1` (Sec. 4).
    pub t1: Vector3<f64>,
    pub t2: Vector3<f64>,
    /// Sweeps of the alternation used.
    pub iterations: usize,
    pub converged: bool,
    /// The two smallest eigenvalues of G at the solution: the smallest is the residual of
    /// Eq. (13); the ratio of the two near 1 means the baselines are not separated.
    pub g_eigenvalues: [f64; 2],
    /// Margin of agreement of Eq. (12) for the pairs 01, 02, 12 (1 = unanimous).
    pub sign_margins: [f64; 3],
    /// The G-eigenvector contradicted the sign of one baseline in some sweep.
    pub baseline_conflict: bool,
}

struct Problem {
    e: [Matrix3<f64>; 3],
    /// `E_ij E_ij^T`, constant over the iterations.
    ee: [Matrix3<f64>; 3],
    /// Sign applied to K12 (Rule 2).
    k12_sign: f64,
    /// Baseline directions whose signs the pairs' matches fixed (cheirality rule only).
    pair_directions: Option<[Vector3<f64>; 2]>,
    /// Set once G has contradicted those signs: only the lengths are fitted afterwards.
    directions_frozen: std::cell::Cell<bool>,
}

impl Problem {
    fn g_matrix(&self, r1: &Matrix3<f64>) -> Matrix6<f64> {
        let m = r1 * self.ee[2] * r1.transpose();
        let mut g = Matrix6::zeros();
        g.fixed_view_mut::<3, 3>(0, 0).copy_from(&(self.ee[0] + m));
        g.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-m));
        g.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-m));
        g.fixed_view_mut::<3, 3>(3, 3).copy_from(&(self.ee[1] + m));
        g
    }

    /// K of Eq. (17): `K = -t x E`.
    fn k(t: &Vector3<f64>, e: &Matrix3<f64>) -> Matrix3<f64> {
        -cross_matrix(t) * e
    }

    /// Translations for R1 (Eq. 14), the eigenvector's sign aligned with `t_prev`; returns
    /// whether a baseline sign had to be defended against G (see the module documentation).
    fn translations(&self, r1: &Matrix3<f64>, t_prev: &Vector6<f64>) -> (Vector6<f64>, bool) {
        let g = self.g_matrix(r1);
        let mut t = smallest_eigenvector6(&g, t_prev);
        if t.dot(t_prev) < 0.0 {
            t = -t;
        }
        let (t1p, t2p) = split(t_prev);
        let (t1, t2) = split(&t);
        let mut conflict = t1.dot(&t1p) < 0.0 || t2.dot(&t2p) < 0.0;
        if let Some([d1, d2]) = self.pair_directions {
            if self.directions_frozen.get() || t1.dot(&d1) < 0.0 || t2.dot(&d2) < 0.0 {
                // G's eigenvector reversed a baseline whose sign the pair's own matches fixed:
                // G cannot separate the baselines (near-collinear centres). From then on the
                // directions are those of the pairs (the null vectors of E01^T and E02^T,
                // which do not depend on R1) and G only fits the two lengths; switching back
                // and forth between the two rules would make the sweep discontinuous and
                // cycle instead of converging.
                conflict = true;
                self.directions_frozen.set(true);
                let (a, b) = constrained_lengths(&g, &d1, &d2).unwrap_or((t1p.norm(), t2p.norm()));
                let (t1, t2) = (d1 * a, d2 * b);
                t = Vector6::new(t1.x, t1.y, t1.z, t2.x, t2.y, t2.z);
            }
        }
        (t, conflict)
    }

    /// One sweep: t from G(R1) (Eq. 14), t12 by Eq. (11), R2 then R1 by Eqs. (19), (20).
    fn sweep(&self, r1: &Matrix3<f64>, r2_prev: &Matrix3<f64>, t_prev: &Vector6<f64>) -> (Matrix3<f64>, Matrix3<f64>, Vector6<f64>, bool) {
        let (t, conflict) = self.translations(r1, t_prev);
        let (t1, t2) = split(&t);
        let t12 = r1.transpose() * (t2 - t1);
        let k01 = Self::k(&t1, &self.e[0]);
        let k02 = Self::k(&t2, &self.e[1]);
        let k12 = Self::k(&t12, &self.e[2]) * self.k12_sign;
        let r2 = rotation_maximising_trace_from(&(k02 + r1 * k12), r2_prev);
        let r1n = rotation_maximising_trace_from(&(k01 + r2 * k12.transpose()), r1);
        (r1n, r2, t, conflict)
    }
}

/// Lengths (a, b) > 0 with `a^2 + b^2 = 1` minimising the G form of Eq. (13) over
/// `t1 = a u1, t2 = b u2`; `None` when the minimum has a, b of opposite signs.
fn constrained_lengths(g: &Matrix6<f64>, u1: &Vector3<f64>, u2: &Vector3<f64>) -> Option<(f64, f64)> {
    let g11 = g.fixed_view::<3, 3>(0, 0);
    let g12 = g.fixed_view::<3, 3>(0, 3);
    let g22 = g.fixed_view::<3, 3>(3, 3);
    let m = nalgebra::Matrix2::new(u1.dot(&(g11 * u1)), u1.dot(&(g12 * u2)), u1.dot(&(g12 * u2)), u2.dot(&(g22 * u2)));
    let eig = m.symmetric_eigen();
    let v = eig.eigenvectors.column(eig.eigenvalues.imin());
    let (a, b) = if v[0] < 0.0 { (-v[0], -v[1]) } else { (v[0], v[1]) };
    (a > 0.0 && b > 0.0).then_some((a, b))
}

fn split(t: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (t.fixed_rows::<3>(0).into_owned(), t.fixed_rows::<3>(3).into_owned())
}

/// Smallest eigenvector of the positive semi-definite G by inverse iteration from `start`
/// (G's smallest eigenvalue is the noise-level residual, far below the next one, so two or
/// three solves suffice); falls back to a full eigendecomposition.
fn smallest_eigenvector6(g: &Matrix6<f64>, start: &Vector6<f64>) -> Vector6<f64> {
    let shift = 1e-13 * g.trace().abs().max(f64::MIN_POSITIVE);
    if let Some(ch) = Cholesky::new(g + Matrix6::identity() * shift) {
        let mut v = start.normalize();
        for _ in 0..50 {
            let w = ch.solve(&v);
            let n = w.norm();
            if !(n.is_finite() && n > 0.0) {
                break;
            }
            let w = w / n;
            let w = if w.dot(&v) < 0.0 { -w } else { w };
            let change = (w - v).amax();
            v = w;
            if change < 1e-15 {
                return v;
            }
        }
        if v.iter().all(|x| x.is_finite()) && (g * v).norm() <= 1e-6 * g.norm() {
            return v;
        }
    }
    let eig = SymmetricEigen::new(*g);
    eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned()
}

fn two_smallest(g: &Matrix6<f64>) -> [f64; 2] {
    let mut ev: Vec<f64> = g.symmetric_eigenvalues().iter().copied().collect();
    ev.sort_by(f64::total_cmp);
    [ev[0].max(0.0), ev[1].max(0.0)]
}

fn rot_log(r: &Matrix3<f64>) -> Vector3<f64> {
    crate::geometry::rotation_log(r)
}

fn rot_exp(w: &Vector3<f64>) -> Matrix3<f64> {
    crate::geometry::rotation_exp(w)
}

/// Translations and rotations from the three essential matrices of Eq. (9) and the pairwise
/// matches (Sec. 7, procedures "translations" and "rotations").
pub fn solve_motion(e: [Matrix3<f64>; 3], points: [PairPoints<'_>; 3], opts: &MotionOptions) -> Result<Motion> {
    for (p, pair) in points.iter().zip(PAIRS) {
        if p.xi.len() < MIN_SIGN_MATCHES || p.xj.len() != p.xi.len() {
            return Err(Error::TooFewMatches { pair, got: p.xi.len().min(p.xj.len()), needed: MIN_SIGN_MATCHES });
        }
    }
    let SignedPairs { mut e, mut t, margins } = signed_pairs(e, &points, opts.sign_rule)?;
    if opts.pair_weights.iter().any(|w| !(w.is_finite() && *w > 0.0)) {
        return Err(Error::invalid("motion_pair_weights", format!("must be finite and positive, got {:?}", opts.pair_weights)));
    }
    // E enters G quadratically and J linearly: scaling E_ij by sqrt(w) weighs the pair by w in G.
    for (ek, w) in e.iter_mut().zip(opts.pair_weights) {
        *ek *= w.sqrt();
    }
    let ee = [e[0] * e[0].transpose(), e[1] * e[1].transpose(), e[2] * e[2].transpose()];
    let pair_directions = (opts.sign_rule == SignRule::Cheirality).then_some([t[0], t[1]]);
    let mut problem = Problem { e, ee, k12_sign: 1.0, pair_directions, directions_frozen: std::cell::Cell::new(false) };

    // Initial rotations (procedure "rotations", steps 1-5). Its inner alternation (step 6) is
    // not run here: the joint sweeps below include it and reach the same fixed point.
    let r1 = rotation_maximising_trace(&Problem::k(&t[0], &problem.e[0]));
    let r2 = rotation_maximising_trace(&Problem::k(&t[1], &problem.e[1]));
    if opts.sign_rule == SignRule::Paper {
        paper_sign_rules(&mut problem, &mut t, &r1, &r2);
    }
    let tv = Vector6::new(t[0].x, t[0].y, t[0].z, t[1].x, t[1].y, t[1].z).normalize();
    let run = alternate(&problem, r1, r2, tv, opts);
    let (r1, r2, iterations, converged) = (run.r1, run.r2, run.iterations, run.converged);
    // Translations consistent with the final R1.
    let (tfin, c) = problem.translations(&r1, &run.t);
    let g = problem.g_matrix(&r1);
    let (mut t1, mut t2) = split(&tfin);
    if opts.sign_rule == SignRule::Paper {
        // The mirror left by Sec. 6: the sign of E01, chosen by the depths of the pair-01 matches.
        let (votes, _) = crate::twoview::depth_votes(&r1, &t1, points[0].xi, points[0].xj);
        if votes < 0.0 {
            t1 = -t1;
            t2 = -t2;
        }
    }
    let motion = Motion {
        r1,
        r2,
        t1,
        t2,
        iterations,
        converged,
        g_eigenvalues: two_smallest(&g),
        sign_margins: margins,
        baseline_conflict: run.conflict | c,
    };
    let finite = motion.r1.iter().chain(motion.r2.iter()).chain(t1.iter()).chain(t2.iter()).all(|v| v.is_finite());
    if !finite {
        return Err(Error::degenerate("the motion computation produced non-finite values"));
    }
    if !converged {
        return Err(Error::NotConverged { stage: "translation-rotation alternation (Sec. 7)", iterations });
    }
    Ok(motion)
}

/// Each pair's E with its sign fixed by the pair's matches, its translation direction and the
/// matches' agreement on the sign.
struct SignedPairs {
    e: [Matrix3<f64>; 3],
    t: [Vector3<f64>; 3],
    margins: [f64; 3],
}

fn signed_pairs(mut e: [Matrix3<f64>; 3], points: &[PairPoints<'_>; 3], rule: SignRule) -> Result<SignedPairs> {
    let mut t = [Vector3::zeros(); 3];
    let mut margins = [0.0; 3];
    match rule {
        SignRule::Cheirality => {
            for i in 0..3 {
                let pm = pair_motion(&e[i], points[i].xi, points[i].xj, PAIRS[i])?;
                e[i] *= pm.essential_sign;
                t[i] = pm.translation;
                margins[i] = pm.sign_margin;
            }
        }
        SignRule::Paper => {
            for i in 0..3 {
                let (ti, _) = smallest_eigenvector(&(e[i] * e[i].transpose()));
                let (s, m) = triple_product_sign(&ti, &e[i], points[i].xi, points[i].xj);
                if m < MIN_SIGN_MARGIN {
                    return Err(Error::degenerate(format!(
                        "pair {:?}: the matches do not agree on the sign of Eq. (12) (margin {m:.3})",
                        PAIRS[i]
                    )));
                }
                t[i] = ti * s;
                margins[i] = m;
            }
        }
    }
    Ok(SignedPairs { e, t, margins })
}

/// The paper's Rules 1 and 2 on the initial rotations.
fn paper_sign_rules(problem: &mut Problem, t: &mut [Vector3<f64>; 3], r1: &Matrix3<f64>, r2: &Matrix3<f64>) {
    // Rule 1: ||E12^T R1^T (t2 - t1)|| > ||E12^T R1^T (t2 + t1)|| => reverse t2 and E02.
    let a = problem.e[2].transpose() * r1.transpose();
    if (a * (t[1] - t[0])).norm() > (a * (t[1] + t[0])).norm() {
        t[1] = -t[1];
        problem.e[1] = -problem.e[1];
    }
    // Rule 2, for the triangle's t12 = R1^T (t2 - t1) that K12 uses from now on:
    // ||E12 - t12 x R1^T R2|| > ||E12 + t12 x R1^T R2|| => reverse K12.
    let t12 = r1.transpose() * (t[1] - t[0]);
    let m = cross_matrix(&t12) * r1.transpose() * r2;
    if (problem.e[2] - m).norm() > (problem.e[2] + m).norm() {
        problem.k12_sign = -1.0;
    }
}

/// Where the alternation of translations and rotations stopped.
struct Alternation {
    r1: Matrix3<f64>,
    r2: Matrix3<f64>,
    /// The translations of the last sweep.
    t: Vector6<f64>,
    iterations: usize,
    converged: bool,
    /// A sweep's eigenvector contradicted a pairwise baseline sign.
    conflict: bool,
}

/// The joint sweeps from `r1`, `r2`, `t` until R1 stops moving, accelerated by Anderson
/// mixing on `x = log(R1_start^T R1)` (safeguarded: a step that does not reduce the residual
/// falls back on the plain iterate, so it never leaves the basin that the plain alternation
/// would converge in).
fn alternate(problem: &Problem, r1: Matrix3<f64>, r2: Matrix3<f64>, t: Vector6<f64>, opts: &MotionOptions) -> Alternation {
    let (mut r2, mut tv) = (r2, t);
    let r_ref = r1;
    let mut x = Vector3::zeros(); // log(R_ref^T R1)
    let mut hist_dx: Vec<Vector3<f64>> = Vec::new();
    let mut hist_dg: Vec<Vector3<f64>> = Vec::new();
    let mut prev: Option<(Vector3<f64>, Vector3<f64>)> = None; // (x, g) of the previous sweep
    let mut converged = false;
    let mut conflict = false;
    let mut iterations = 0;
    // The plain iterate and residual at the previous point, to fall back on.
    let mut fallback: Option<(Vector3<f64>, f64)> = None;
    while iterations < opts.max_iterations {
        iterations += 1;
        let r1_cur = r_ref * rot_exp(&x);
        let (r1n, r2n, tn, c) = problem.sweep(&r1_cur, &r2, &tv);
        conflict |= c;
        tv = tn;
        r2 = r2n;
        let fx = rot_log(&(r_ref.transpose() * r1n));
        let gres = fx - x;
        let res = gres.norm();
        if res < opts.tolerance {
            x = fx;
            converged = true;
            break;
        }
        if !opts.accelerate {
            x = fx;
            continue;
        }
        if let Some((plain, prev_res)) = fallback {
            if res >= prev_res {
                hist_dx.clear();
                hist_dg.clear();
                prev = None;
                fallback = None;
                x = plain;
                continue;
            }
        }
        if let Some((px, pg)) = prev {
            hist_dx.push(x - px);
            hist_dg.push(gres - pg);
            if hist_dx.len() > 3 {
                hist_dx.remove(0);
                hist_dg.remove(0);
            }
        }
        prev = Some((x, gres));
        fallback = Some((fx, res));
        x = anderson_step(&x, &gres, &hist_dx, &hist_dg).unwrap_or(fx);
    }
    Alternation { r1: r_ref * rot_exp(&x), r2, t: tv, iterations, converged, conflict }
}

/// `x + g - (dX + dG) gamma` with `gamma = argmin |g - dG gamma|` (Anderson, type II), by the
/// regularised normal equations of at most three columns.
fn anderson_step(x: &Vector3<f64>, g: &Vector3<f64>, dx: &[Vector3<f64>], dg: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    let m = dg.len();
    if m == 0 {
        return None;
    }
    let mut normal = Matrix3::identity();
    let mut rhs = Vector3::zeros();
    for j in 0..m {
        for k in 0..m {
            normal[(j, k)] = dg[j].dot(&dg[k]);
        }
        rhs[j] = dg[j].dot(g);
    }
    let reg = 1e-12 * (0..m).map(|j| normal[(j, j)]).sum::<f64>();
    for j in 0..m {
        normal[(j, j)] += reg;
    }
    let gamma = normal.cholesky()?.solve(&rhs);
    let mut out = x + g;
    for j in 0..m {
        out -= (dx[j] + dg[j]) * gamma[j];
    }
    out.iter().all(|v| v.is_finite()).then_some(out)
}
