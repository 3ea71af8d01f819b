//! Joint refinement of the three cameras on the pairwise matches (robust initialiser).
//!
//! The decomposition (Secs. 3-7) takes three fundamental matrices estimated independently, and
//! with real matches they are mutually inconsistent: Eq. (5) then has no exact solution and the
//! motion is pulled by the worst F. Here the three F's are instead *generated* by the cameras,
//! `F_ij = K_j^-T [t_ij]x R_ij K_i^-1` (focal lengths, two rotations, two centres: 14 degrees of
//! freedom against 21 for three free F's), and those parameters are fitted to the matches of
//! all three pairs at once by minimising a robust (Cauchy) sum of Sampson errors. No 3-D points
//! are involved: this is a three-view analogue of the two-view refinement that PoseLib runs
//! inside its shared-focal estimator, and much lighter than bundle adjustment. The inliers are
//! then reselected from all the candidate matches with the consistent F's, which recovers
//! matches that an inconsistent F rejected, and the fit repeated.
//!
//! Pairwise epipolar constraints leave the geometry weakly determined when the centres are
//! nearly collinear (every point is then near the trifocal plane, where transfer degenerates):
//! on such real triplets the pairwise fit converges to focal lengths 10-20 % off even when started
//! at the true cameras, while the three-view tracks reproject there by pixels. Points seen in all
//! three images are therefore a second term: each is triangulated linearly from its three
//! observations (Eq. 27) and its reprojection errors count, under the same Cauchy loss. The point
//! is a function of the cameras, not a parameter (no bundle adjustment); its Jacobian goes
//! through the triangulation's normal equations (`track_term.rs`).
//!
//! Parameters: log focal lengths (`f = f_start exp(s)`, so a step cannot make a focal length
//! negative), left rotation increments `R_k <- exp([w_k]x) R_k` for cameras 1 and 2, camera 1's
//! centre on the unit sphere (the gauge |C1 - C0| = 1, camera 0 = world) and camera 2's centre.
//! Levenberg-Marquardt on the iteratively reweighted normal equations, with the exact Jacobian:
//! the Sampson error's gradient with respect to F (chain rule below) times F's derivatives with
//! respect to the parameters.

mod cauchy;
mod pair_term;
mod track_term;

use crate::error::{Error, Result};
use crate::frame::check_points;
use crate::geometry::{cross_matrix, rotation_exp, rotation_maximising_trace};
use crate::lm;
use crate::views::{Camera, PairMatches, PAIRS};
use crate::sampson::sampson;
use pair_term::{pair_normal_sums, CentredPair};
use track_term::{ProjectionDerivative, Tracks, MAX_PARAMETERS};
use nalgebra::{DMatrix, DVector, Dyn, Matrix3, Matrix3x4, SMatrix, SVector, Vector2, Vector3};

/// Largest `|R^T R - I|` (Frobenius) of a rotation given as input.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-3;

/// Allowed scale of the Cauchy loss (pixels).
pub const LOSS_SCALE_RANGE: (f64, f64) = (1e-6, 1e6);

/// Inliers a pair needs (the fundamental matrix has 7 degrees of freedom).
pub const MIN_PAIR_INLIERS: usize = 8;

/// A fit stops when a step lowers the robust cost by less than this fraction of it (Ceres's
/// default `function_tolerance`). The cost's own statistical spread over thousands of matches
/// is many orders larger, and on real and forward-moving triplets the focal lengths then stand
/// within about 1e-5 of their values at a 1e-11 tolerance, far inside their standard
/// deviations (1e-3 and more), at half the iterations: the Gauss-Newton model of the Sampson
/// errors near in-image epipoles is poor, and LM creeps along such valleys for tens of steps
/// that change the cost by 1e-6 to 1e-10 of itself. Exact data still converge fully: there each
/// step divides the cost by a large factor, until the step itself is negligible.
pub const FUNCTION_TOLERANCE: f64 = 1e-6;

/// A fit also stops when the step's norm (log focal lengths, radians, unit baseline) is below this.
const STEP_TOLERANCE: f64 = 1e-11;

/// Which focal lengths the refinement fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FocalFit {
    /// Three independent focal lengths.
    #[default]
    Free,
    /// One focal length for all three cameras (started at the geometric mean of the given ones).
    Shared,
    /// The given focal lengths are held.
    Held,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpipolarOptions {
    pub focal: FocalFit,
    /// Scale of the Cauchy loss, pixels of Sampson error.
    pub loss_scale_px: f64,
    /// A match is an inlier when its Sampson error is below this, pixels.
    pub inlier_px: f64,
    /// Reselections of the inliers after the first fit (each followed by a fit).
    pub reselections: usize,
    /// Levenberg-Marquardt iterations per fit.
    pub max_iterations: usize,
    /// A weak prior on the focal lengths, for views that do not determine them.
    pub focal_prior: Option<FocalPrior>,
}

/// Gaussian prior on the log focal lengths: `0.5 ((ln f_k - ln prior_k) / log_sigma)^2` per
/// camera joins the cost. The data terms count residuals in pixels, as if the noise were 1 px,
/// so `log_sigma` is relative to that: focal lengths the matches determine well move little
/// (a test: determined to ~1 % at 0.3 px noise, they move by about one standard deviation
/// towards a prior 30 % off with `log_sigma` 0.3, 100x less with 3), and those the matches do
/// not determine stay near the prior.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FocalPrior {
    pub focal: [f64; 3],
    pub log_sigma: f64,
}

impl Default for EpipolarOptions {
    fn default() -> Self {
        EpipolarOptions { focal: FocalFit::Free, loss_scale_px: 1.0, inlier_px: 1.0, reselections: 2, max_iterations: 50, focal_prior: None }
    }
}

/// The refined cameras and how well they explain the matches.
#[derive(Debug, Clone, PartialEq)]
pub struct EpipolarFit {
    /// Camera 0 = world, |C1 - C0| = 1.
    pub cameras: [Camera; 3],
    /// Per pair (01, 02, 12), which of the given matches are inliers of the refined cameras.
    pub inliers: [Vec<bool>; 3],
    /// RMS Sampson error (pixels) of the final inliers under the starting and the refined cameras.
    pub rms_start_px: f64,
    pub rms_px: f64,
    /// Levenberg-Marquardt iterations over all fits.
    pub iterations: usize,
    /// Whether the last fit met its stopping rule before `max_iterations`.
    pub converged: bool,
    /// Relative standard deviation of each focal length implied by the matches (Gauss-Newton
    /// covariance at the solution; 0 for held focal lengths): how well the pairwise matches
    /// determine them. It does not include the error of the model (e.g. of the principal points).
    pub focal_std: [f64; 3],
    /// The robust cost at the refined cameras over *every* given match and track (not only the
    /// inliers), plus the focal prior's term, in the objective's own units (pixels^2):
    /// refinements of the same matches, tracks and prior from different starts are compared by it.
    pub cost: f64,
}

/// The state being fitted: focal lengths, rotations and centres (camera 0 = world).
#[derive(Debug, Clone, Copy)]
struct State {
    focal: [f64; 3],
    rotation: [Matrix3<f64>; 3],
    centre: [Vector3<f64>; 3],
}

impl State {
    /// `F_ij` of a pair in coordinates centred on the principal points:
    /// `D_j R_j [C_i - C_j]x R_i^T D_i` with `D = diag(1/f, 1/f, 1)` (since
    /// `[t_ij]x R_ij = R_j [C_i - C_j]x R_i^T`). The Sampson error does not change under the
    /// shift of origin, so it is the pixel Sampson error of the pixel F.
    fn essential(&self, i: usize, j: usize) -> Matrix3<f64> {
        self.rotation[j] * cross_matrix(&(self.centre[i] - self.centre[j])) * self.rotation[i].transpose()
    }

    fn fundamental(&self, i: usize, j: usize) -> Matrix3<f64> {
        scale_rows_cols(&self.essential(i, j), self.focal[j], self.focal[i])
    }

    /// `P_k = K_k [R_k | -R_k C_k]` in coordinates centred on the principal points.
    fn projections(&self) -> [Matrix3x4<f64>; 3] {
        [0, 1, 2].map(|k| {
            let mut rt = Matrix3x4::zeros();
            rt.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation[k]);
            rt.set_column(3, &(-(self.rotation[k] * self.centre[k])));
            Matrix3::from_diagonal(&Vector3::new(self.focal[k], self.focal[k], 1.0)) * rt
        })
    }

    fn cameras(&self, principal_points: &[Vector2<f64>; 3]) -> [Camera; 3] {
        [0, 1, 2].map(|k| Camera {
            focal_length: self.focal[k],
            principal_point: principal_points[k],
            rotation: self.rotation[k],
            translation: -(self.rotation[k] * self.centre[k]),
        })
    }
}

/// `diag(1/fr, 1/fr, 1) M diag(1/fc, 1/fc, 1)`.
fn scale_rows_cols(m: &Matrix3<f64>, fr: f64, fc: f64) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| m[(r, c)] * if r < 2 { 1.0 / fr } else { 1.0 } * if c < 2 { 1.0 / fc } else { 1.0 })
}

/// An orthonormal basis of the plane orthogonal to the unit vector `u`.
fn tangent_basis(u: &Vector3<f64>) -> [Vector3<f64>; 2] {
    let helper = if u.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = u.cross(&helper).normalize();
    [e1, u.cross(&e1)]
}

/// Layout of the parameter vector: focal steps, w1, w2, C1 tangent step, C2 step.
struct Layout {
    n_focal: usize,
    focal: FocalFit,
}

impl Layout {
    fn len(&self) -> usize {
        self.n_focal + 11
    }

    /// The focal step of camera k, if it has one.
    fn focal_index(&self, k: usize) -> Option<usize> {
        match self.focal {
            FocalFit::Free => Some(k),
            FocalFit::Shared => Some(0),
            FocalFit::Held => None,
        }
    }

    fn apply(&self, s: &State, delta: &DVector<f64>) -> State {
        let mut out = *s;
        for k in 0..3 {
            if let Some(i) = self.focal_index(k) {
                out.focal[k] = s.focal[k] * delta[i].exp();
            }
        }
        let o = self.n_focal;
        out.rotation[1] = rotation_exp(&Vector3::new(delta[o], delta[o + 1], delta[o + 2])) * s.rotation[1];
        out.rotation[2] = rotation_exp(&Vector3::new(delta[o + 3], delta[o + 4], delta[o + 5])) * s.rotation[2];
        let [e1, e2] = tangent_basis(&s.centre[1]);
        out.centre[1] = (s.centre[1] + e1 * delta[o + 6] + e2 * delta[o + 7]).normalize();
        out.centre[2] = s.centre[2] + Vector3::new(delta[o + 8], delta[o + 9], delta[o + 10]);
        out
    }

    /// Derivatives of the centred projection matrices `P_k = D_k [R_k | -R_k C_k]`,
    /// `D_k = diag(f_k, f_k, 1)`: `dP/ds_k = diag(f_k, f_k, 0) [R_k | -R_k C_k]`,
    /// `dP/dw = D [e_a]x [R | -R C]` and `dP/dC = D [0 | -R dC]`.
    fn projection_derivatives(&self, s: &State) -> Vec<ProjectionDerivative> {
        let projections = s.projections();
        let mut out = Vec::with_capacity(MAX_PARAMETERS + 2);
        for (k, p) in projections.iter().enumerate() {
            if let Some(parameter) = self.focal_index(k) {
                let mut dp = *p;
                dp.row_mut(2).fill(0.0);
                out.push(ProjectionDerivative { parameter, view: k, dp });
            }
        }
        let o = self.n_focal;
        let unit = [Vector3::x(), Vector3::y(), Vector3::z()];
        let scaling = |k: usize| Matrix3::from_diagonal(&Vector3::new(s.focal[k], s.focal[k], 1.0));
        for (view, block) in [(1, o), (2, o + 3)] {
            let rt = Matrix3::from_diagonal(&Vector3::new(1.0 / s.focal[view], 1.0 / s.focal[view], 1.0)) * projections[view];
            for (a, ea) in unit.iter().enumerate() {
                out.push(ProjectionDerivative { parameter: block + a, view, dp: scaling(view) * cross_matrix(ea) * rt });
            }
        }
        let centre_step = |view: usize, dc: &Vector3<f64>| {
            let mut dp = Matrix3x4::zeros();
            dp.set_column(3, &(-(scaling(view) * (s.rotation[view] * dc))));
            dp
        };
        let [t1, t2] = tangent_basis(&s.centre[1]);
        out.push(ProjectionDerivative { parameter: o + 6, view: 1, dp: centre_step(1, &t1) });
        out.push(ProjectionDerivative { parameter: o + 7, view: 1, dp: centre_step(1, &t2) });
        for (a, ea) in unit.iter().enumerate() {
            out.push(ProjectionDerivative { parameter: o + 8 + a, view: 2, dp: centre_step(2, ea) });
        }
        out
    }

    /// Derivatives of the centred `F_ij` with respect to every parameter.
    fn fundamental_derivatives(&self, s: &State, i: usize, j: usize) -> Vec<Matrix3<f64>> {
        let e = s.essential(i, j);
        let f = scale_rows_cols(&e, s.focal[j], s.focal[i]);
        let p = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0));
        let mut d = vec![Matrix3::zeros(); self.len()];
        // dD/ds = -P D: the row scaling belongs to camera j, the column scaling to camera i.
        if let Some(k) = self.focal_index(j) {
            d[k] -= p * f;
        }
        if let Some(k) = self.focal_index(i) {
            d[k] -= f * p;
        }
        let o = self.n_focal;
        let unit = [Vector3::x(), Vector3::y(), Vector3::z()];
        for (a, ea) in unit.iter().enumerate() {
            let ex = cross_matrix(ea);
            // dR_k = [e_a]x R_k: dE/dw_j = [e_a]x E, dE/dw_i = -E [e_a]x.
            for (cam, block) in [(1, o), (2, o + 3)] {
                let mut de = Matrix3::zeros();
                if cam == j {
                    de += ex * e;
                }
                if cam == i {
                    de -= e * ex;
                }
                d[block + a] += scale_rows_cols(&de, s.focal[j], s.focal[i]);
            }
        }
        // dE/dC_i = R_j [dC]x R_i^T, dE/dC_j = -R_j [dC]x R_i^T.
        let centre_derivative = |dc: &Vector3<f64>, cam: usize| -> Matrix3<f64> {
            let base = s.rotation[j] * cross_matrix(dc) * s.rotation[i].transpose();
            let sign = if cam == i { 1.0 } else if cam == j { -1.0 } else { 0.0 };
            scale_rows_cols(&(base * sign), s.focal[j], s.focal[i])
        };
        let [t1, t2] = tangent_basis(&s.centre[1]);
        d[o + 6] += centre_derivative(&t1, 1);
        d[o + 7] += centre_derivative(&t2, 1);
        for (a, ea) in unit.iter().enumerate() {
            d[o + 8 + a] += centre_derivative(ea, 2);
        }
        d
    }
}

/// A match's Sampson error, infinite where it is undefined: such a match is no inlier, and a
/// state that puts a selected match there has an infinite cost (so LM rejects the step).
fn sampson_or_infinite(f: &Matrix3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    sampson(f, a, b).map_or(f64::INFINITY, |s| s.error())
}

fn tracks_cost(s: &State, tracks: &Tracks, scale: f64) -> f64 {
    cauchy::cost_sum(track_term::residuals(&s.projections(), tracks).as_flattened(), scale)
}

/// The prior's residuals `(ln f_k - ln prior_k) / log_sigma` (zero without a prior).
fn prior_residuals(s: &State, prior: Option<&FocalPrior>) -> [f64; 3] {
    prior.map_or([0.0; 3], |p| [0, 1, 2].map(|k| (s.focal[k] / p.focal[k]).ln() / p.log_sigma))
}

fn robust_cost(
    s: &State,
    pairs: &[CentredPair; 3],
    sel: &[Vec<usize>; 3],
    tracks: &Tracks,
    scale: f64,
    prior: Option<&FocalPrior>,
) -> f64 {
    let pair_cost = |k: usize| {
        let (i, j) = PAIRS[k];
        let f = s.fundamental(i, j);
        let errors: Vec<f64> = sel[k].iter().map(|&m| sampson_or_infinite(&f, &pairs[k].a[m], &pairs[k].b[m])).collect();
        cauchy::cost_sum(&errors, scale)
    };
    // Concurrent parts, added in one fixed order (as `normal_equations`).
    let (tracks, pair) = rayon::join(|| tracks_cost(s, tracks, scale), || [0, 1, 2].map(pair_cost));
    prior_residuals(s, prior).iter().map(|r| 0.5 * r * r).sum::<f64>() + tracks + pair.iter().sum::<f64>()
}

/// `J^T W J` and `J^T W r` of the Sampson residuals of the selected matches, with the Cauchy
/// weights `1 / (1 + r^2/s^2)` of the iteratively reweighted problem (`None`: unweighted).
fn normal_equations(
    state: &State,
    layout: &Layout,
    pairs: &[CentredPair; 3],
    sel: &[Vec<usize>; 3],
    tracks: &Tracks,
    scale: Option<f64>,
) -> (DMatrix<f64>, DVector<f64>) {
    let track_part = || {
        if tracks.is_empty() {
            return (SMatrix::<f64, MAX_PARAMETERS, MAX_PARAMETERS>::zeros(), SVector::<f64, MAX_PARAMETERS>::zeros());
        }
        track_term::normal_equations(&state.projections(), &layout.projection_derivatives(state), tracks, scale)
    };
    // A match's row of J is D^T vec(dSampson/dF), D the 9 x n derivatives of F (one per pair),
    // so each pair adds D^T (sum w v v^T) D: a 9 x 9 sum per match instead of n x n.
    let pair_sums = |k: usize| {
        let (i, j) = PAIRS[k];
        pair_normal_sums(&state.fundamental(i, j), &pairs[k], &sel[k], scale)
    };
    // The tracks and the pairs' 9 x 9 sums are independent: computed concurrently (a lone fit
    // would leave a core idle), then added in one fixed order, so the result does not depend
    // on the threads.
    let ((mut h, mut g), sums) = rayon::join(track_part, || {
        let (s0, (s1, s2)) = rayon::join(|| pair_sums(0), || rayon::join(|| pair_sums(1), || pair_sums(2)));
        [s0, s1, s2]
    });
    for (k, (m, b)) in sums.iter().enumerate() {
        let (i, j) = PAIRS[k];
        let df = layout.fundamental_derivatives(state, i, j);
        let mut d = SMatrix::<f64, 9, MAX_PARAMETERS>::zeros();
        for (p, dp) in df.iter().enumerate() {
            d.set_column(p, &SVector::<f64, 9>::from_column_slice(dp.as_slice()));
        }
        h += d.transpose() * m * d;
        g += d.transpose() * b;
    }
    let n = layout.len();
    (DMatrix::from_fn(n, n, |r, c| h[(r, c)]), DVector::from_fn(n, |r, _| g[r]))
}

/// Relative standard deviations of the focal lengths at the solution: the Gauss-Newton
/// covariance `sigma^2 (J^T J)^-1` of the log focal lengths, `sigma^2` the residual variance of
/// the inliers. Infinite when the focal lengths are not determined (singular normal equations).
fn focal_std(state: &State, layout: &Layout, pairs: &[CentredPair; 3], sel: &[Vec<usize>; 3]) -> [f64; 3] {
    // The pairwise matches only: the tracks' residuals are not independent of them.
    let (h, _) = normal_equations(state, layout, pairs, sel, &Tracks::new(&[]), None);
    let count: usize = sel.iter().map(Vec::len).sum();
    let dof = count.saturating_sub(layout.len()).max(1) as f64;
    let sigma2 = rms(state, pairs, sel).powi(2) * count as f64 / dof;
    // Scaled to unit diagonal so that the focal and motion blocks are commensurate.
    let d = DVector::from_iterator(h.nrows(), (0..h.nrows()).map(|k| h[(k, k)].max(f64::MIN_POSITIVE).sqrt()));
    let scaled = DMatrix::from_fn(h.nrows(), h.ncols(), |r, c| h[(r, c)] / (d[r] * d[c]));
    let inverse = scaled.cholesky().map(|c| c.inverse());
    [0, 1, 2].map(|k| match (layout.focal_index(k), &inverse) {
        (None, _) => 0.0,
        (Some(i), Some(inv)) => (sigma2 * inv[(i, i)]).max(0.0).sqrt() / d[i],
        (Some(_), None) => f64::INFINITY,
    })
}

/// One fit's problem for [`lm::minimise`]: the selected matches and the tracks under the
/// Cauchy loss, plus the focal prior.
struct FitProblem<'a> {
    layout: &'a Layout,
    pairs: &'a [CentredPair; 3],
    sel: &'a [Vec<usize>; 3],
    tracks: &'a Tracks,
    opts: &'a EpipolarOptions,
}

impl lm::Problem<Dyn> for FitProblem<'_> {
    type Params = State;

    fn cost(&self, state: &State) -> f64 {
        // A focal length that is not positive and finite is no camera: no step goes there.
        if !state.focal.iter().all(|f| f.is_finite() && *f > 0.0) {
            return f64::INFINITY;
        }
        robust_cost(state, self.pairs, self.sel, self.tracks, self.opts.loss_scale_px, self.opts.focal_prior.as_ref())
    }

    fn normal_equations(&self, state: &State) -> (DMatrix<f64>, DVector<f64>) {
        let (mut h, mut g) = normal_equations(state, self.layout, self.pairs, self.sel, self.tracks, Some(self.opts.loss_scale_px));
        if let Some(prior) = &self.opts.focal_prior {
            // d(ln f_k)/d(s_k) = 1: each camera's residual has slope 1/log_sigma in its focal step.
            for (k, r) in prior_residuals(state, Some(prior)).iter().enumerate() {
                if let Some(i) = self.layout.focal_index(k) {
                    h[(i, i)] += 1.0 / (prior.log_sigma * prior.log_sigma);
                    g[i] += r / prior.log_sigma;
                }
            }
        }
        (h, g)
    }

    fn step(&self, state: &State, delta: &DVector<f64>) -> State {
        self.layout.apply(state, delta)
    }

    fn converged(&self, step: &lm::Accepted<'_, State, Dyn>) -> bool {
        let small_decrease = step.costs.is_some_and(|(old, new)| (old - new) / old.max(f64::MIN_POSITIVE) < FUNCTION_TOLERANCE);
        small_decrease || step.delta.norm() < STEP_TOLERANCE
    }
}

/// The fits' Levenberg-Marquardt: Marquardt's scaled damping from 1e-4, divided by 10 after an
/// accepted step and multiplied by 10 after a rejected one, until it reaches 1e12.
fn lm_options(max_iterations: usize) -> lm::Options {
    lm::Options {
        max_iterations,
        damping: lm::Damping::Scaled { floor: 1e-12 },
        acceptance: lm::Acceptance::LowerCost,
        initial_lambda: 1e-4,
        decrease: 0.1,
        min_lambda: 1e-12,
        increase: 10.0,
        max_lambda: 1e12,
        max_tries: usize::MAX,
    }
}

/// One Levenberg-Marquardt fit on the selected matches. A fit in which no step lowers the cost
/// has converged (a minimum to within rounding).
fn fit(start: State, layout: &Layout, pairs: &[CentredPair; 3], sel: &[Vec<usize>; 3], tracks: &Tracks, opts: &EpipolarOptions) -> lm::Fit<State> {
    lm::minimise(&FitProblem { layout, pairs, sel, tracks, opts }, start, &lm_options(opts.max_iterations))
}

fn validate(cameras: &[Camera; 3], matches: &[PairMatches<'_>; 3], opts: &EpipolarOptions) -> Result<()> {
    for (k, c) in cameras.iter().enumerate() {
        if !(c.focal_length.is_finite() && c.focal_length > 0.0) {
            return Err(Error::invalid(format!("cameras[{k}].focal_length"), format!("{} is not a positive finite number", c.focal_length)));
        }
        let finite = c.principal_point.iter().chain(c.rotation.iter()).chain(c.translation.iter()).all(|v| v.is_finite());
        if !finite {
            return Err(Error::invalid(format!("cameras[{k}]"), "has a non-finite principal point, rotation or translation"));
        }
        // Rotations read from files carry a few digits only: within ORTHONORMAL_TOLERANCE they
        // are projected onto the nearest rotation.
        if (c.rotation.transpose() * c.rotation - Matrix3::identity()).norm() > ORTHONORMAL_TOLERANCE || c.rotation.determinant() < 0.0 {
            return Err(Error::invalid(format!("cameras[{k}].rotation"), "is not a rotation matrix"));
        }
    }
    for (name, v) in [("loss_scale_px", opts.loss_scale_px), ("inlier_px", opts.inlier_px)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(Error::invalid(name, format!("must be positive and finite, got {v}")));
        }
    }
    // The Cauchy cost is s^2 log(1 + r^2 / s^2): s^2 must neither underflow nor overflow.
    if !(LOSS_SCALE_RANGE.0..=LOSS_SCALE_RANGE.1).contains(&opts.loss_scale_px) {
        return Err(Error::invalid(
            "loss_scale_px",
            format!("must be between {:e} and {:e} pixels, got {}", LOSS_SCALE_RANGE.0, LOSS_SCALE_RANGE.1, opts.loss_scale_px),
        ));
    }
    if opts.max_iterations == 0 {
        return Err(Error::invalid("max_iterations", "must be at least 1"));
    }
    if let Some(p) = &opts.focal_prior {
        if !p.focal.iter().all(|f| f.is_finite() && *f > 0.0) {
            return Err(Error::invalid("focal_prior", format!("focal lengths must be positive and finite, got {:?}", p.focal)));
        }
        if !(p.log_sigma.is_finite() && (1e-6..=10.0).contains(&p.log_sigma)) {
            return Err(Error::invalid("focal_prior", format!("log_sigma must be between 1e-6 and 10, got {}", p.log_sigma)));
        }
    }
    for (m, (i, j)) in matches.iter().zip(PAIRS) {
        let name = format!("matches{i}{j}");
        if m.points_i.len() != m.points_j.len() {
            return Err(Error::invalid(name, format!("has {} points in image {i} but {} in image {j}", m.points_i.len(), m.points_j.len())));
        }
        check_points(m.points_i, &name)?;
        check_points(m.points_j, &name)?;
    }
    Ok(())
}

/// The cameras, in the gauge camera 0 = world, |C1 - C0| = 1.
fn gauge_state(cameras: &[Camera; 3], focal: FocalFit) -> Result<State> {
    let rotations = cameras.map(|c| rotation_maximising_trace(&c.rotation));
    let centres = [0, 1, 2].map(|k| -(rotations[k].transpose() * cameras[k].translation));
    let (r0, c0) = (rotations[0], centres[0]);
    let distance = (centres[1] - c0).norm();
    if !(distance > 0.0) {
        return Err(Error::degenerate("cameras 0 and 1 have the same centre: the pairwise matches do not fix their baseline"));
    }
    let mut focal_lengths = cameras.map(|c| c.focal_length);
    if focal == FocalFit::Shared {
        let mean = focal_lengths.iter().map(|f| f.ln()).sum::<f64>() / 3.0;
        focal_lengths = [mean.exp(); 3];
    }
    Ok(State {
        focal: focal_lengths,
        rotation: rotations.map(|r| r * r0.transpose()),
        centre: centres.map(|c| r0 * (c - c0) / distance),
    })
}

fn select(state: &State, pairs: &[CentredPair; 3], inlier_px: f64) -> [Vec<usize>; 3] {
    [0, 1, 2].map(|k| {
        let (i, j) = PAIRS[k];
        let f = state.fundamental(i, j);
        (0..pairs[k].a.len()).filter(|&m| sampson_or_infinite(&f, &pairs[k].a[m], &pairs[k].b[m]).abs() < inlier_px).collect()
    })
}

fn check_counts(sel: &[Vec<usize>; 3]) -> Result<()> {
    for (s, pair) in sel.iter().zip(PAIRS) {
        if s.len() < MIN_PAIR_INLIERS {
            return Err(Error::TooFewMatches { pair, got: s.len(), needed: MIN_PAIR_INLIERS });
        }
    }
    Ok(())
}

fn rms(state: &State, pairs: &[CentredPair; 3], sel: &[Vec<usize>; 3]) -> f64 {
    let (mut sum, mut count) = (0.0, 0usize);
    for (k, &(i, j)) in PAIRS.iter().enumerate() {
        let f = state.fundamental(i, j);
        for &m in &sel[k] {
            sum += sampson_or_infinite(&f, &pairs[k].a[m], &pairs[k].b[m]).powi(2);
            count += 1;
        }
    }
    (sum / count.max(1) as f64).sqrt()
}

/// Refine the three cameras on the matches of the pairs (0,1), (0,2), (1,2) (pixels), starting
/// from `cameras` (principal points held). `initial_inliers` (per pair, one flag per match)
/// selects the matches of the first fit, e.g. the inliers of each pair's robust F; without it
/// they are the matches within `inlier_px` of the starting cameras' epipolar geometry.
/// `tracks` (pixels in views 0, 1, 2; may be empty) add their reprojection errors; they are not
/// reselected (the Cauchy loss bounds a wrong track's pull).
pub fn refine_on_matches(
    cameras: &[Camera; 3],
    matches: &[PairMatches<'_>; 3],
    initial_inliers: Option<&[Vec<bool>; 3]>,
    tracks: &[[[f64; 2]; 3]],
    opts: &EpipolarOptions,
) -> Result<EpipolarFit> {
    validate(cameras, matches, opts)?;
    for (k, t) in tracks.iter().enumerate() {
        if !t.iter().flatten().all(|v| v.is_finite() && v.abs() < 1e8) {
            return Err(Error::invalid("tracks", format!("track {k} has a non-finite or out-of-range coordinate")));
        }
    }
    let start = gauge_state(cameras, opts.focal)?;
    let pp = cameras.map(|c| c.principal_point);
    let pairs: [CentredPair; 3] = [0, 1, 2].map(|k| {
        let (i, j) = PAIRS[k];
        let centred = |p: &[f64; 2], c: &Vector2<f64>| Vector3::new(p[0] - c.x, p[1] - c.y, 1.0);
        CentredPair {
            a: matches[k].points_i.iter().map(|p| centred(p, &pp[i])).collect(),
            b: matches[k].points_j.iter().map(|p| centred(p, &pp[j])).collect(),
        }
    });
    let mut sel = match initial_inliers {
        Some(flags) => {
            for (k, (fl, (i, j))) in flags.iter().zip(PAIRS).enumerate() {
                if fl.len() != pairs[k].a.len() {
                    return Err(Error::invalid(
                        format!("initial_inliers{i}{j}"),
                        format!("has {} flags for {} matches", fl.len(), pairs[k].a.len()),
                    ));
                }
            }
            flags.clone().map(|fl| fl.iter().enumerate().filter(|(_, &x)| x).map(|(m, _)| m).collect())
        }
        None => select(&start, &pairs, opts.inlier_px),
    };
    check_counts(&sel)?;
    let tracks: Vec<[Vector2<f64>; 3]> =
        tracks.iter().map(|t| [0, 1, 2].map(|v| Vector2::new(t[v][0] - pp[v].x, t[v][1] - pp[v].y))).collect();
    let tracks = Tracks::new(&tracks);
    let layout = Layout { n_focal: match opts.focal { FocalFit::Free => 3, FocalFit::Shared => 1, FocalFit::Held => 0 }, focal: opts.focal };
    let first = fit(start, &layout, &pairs, &sel, &tracks, opts);
    let (mut state, mut iterations, mut converged) = (first.params, first.iterations, first.converged);
    for _ in 0..opts.reselections {
        let reselected = select(&state, &pairs, opts.inlier_px);
        if check_counts(&reselected).is_err() || reselected == sel {
            break;
        }
        sel = reselected;
        let next = fit(state, &layout, &pairs, &sel, &tracks, opts);
        state = next.params;
        iterations += next.iterations;
        converged = next.converged;
    }
    if !state.focal.iter().chain(state.centre.iter().flat_map(|c| c.iter())).all(|v| v.is_finite()) {
        return Err(Error::NotConverged { stage: "epipolar refinement", iterations });
    }
    let inliers = [0, 1, 2].map(|k| {
        let mut flags = vec![false; pairs[k].a.len()];
        for &m in &sel[k] {
            flags[m] = true;
        }
        flags
    });
    Ok(EpipolarFit {
        cameras: state.cameras(&pp),
        inliers,
        rms_start_px: rms(&start, &pairs, &sel),
        rms_px: rms(&state, &pairs, &sel),
        iterations,
        converged,
        focal_std: focal_std(&state, &layout, &pairs, &sel),
        cost: robust_cost(
            &state,
            &pairs,
            &pairs.each_ref().map(|p| (0..p.a.len()).collect()),
            &tracks,
            opts.loss_scale_px,
            opts.focal_prior.as_ref(),
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> State {
        State {
            focal: [900.0, 1100.0, 1300.0],
            rotation: [Matrix3::identity(), rotation_exp(&Vector3::new(0.1, -0.3, 0.05)), rotation_exp(&Vector3::new(-0.2, 0.4, 0.1))],
            centre: [Vector3::zeros(), Vector3::new(0.8, 0.1, 0.2).normalize(), Vector3::new(1.5, -0.4, 0.6)],
        }
    }

    #[test]
    fn the_derivatives_of_f_match_central_differences() {
        for focal in [FocalFit::Free, FocalFit::Shared, FocalFit::Held] {
            let layout = Layout { n_focal: match focal { FocalFit::Free => 3, FocalFit::Shared => 1, FocalFit::Held => 0 }, focal };
            let s = state();
            for (i, j) in PAIRS {
                let analytic = layout.fundamental_derivatives(&s, i, j);
                for p in 0..layout.len() {
                    let h = 1e-6;
                    let mut d = DVector::zeros(layout.len());
                    d[p] = h;
                    let plus = layout.apply(&s, &d).fundamental(i, j);
                    d[p] = -h;
                    let minus = layout.apply(&s, &d).fundamental(i, j);
                    let numeric = (plus - minus) / (2.0 * h);
                    let scale = s.fundamental(i, j).norm();
                    assert!((numeric - analytic[p]).norm() < 1e-8 * scale, "{focal:?} pair ({i},{j}) parameter {p}");
                }
            }
        }
    }

    /// The cost's residuals of one track.
    fn track_residuals(projections: &[Matrix3x4<f64>; 3], track: &[Vector2<f64>; 3]) -> Option<[f64; 6]> {
        track_term::residuals(projections, &Tracks::new(&[*track])).first().copied()
    }

    #[test]
    fn the_track_jacobian_matches_central_differences() {
        let s = state();
        // A point in front of the three cameras, observed with a few pixels of noise.
        let x = Vector3::new(0.6, -0.2, 4.0).push(1.0);
        let track = s.projections().map(|p| {
            let q = p * x;
            Vector2::new(q.x / q.z, q.y / q.z)
        });
        let track = [track[0] + Vector2::new(2.0, -1.0), track[1] + Vector2::new(-3.0, 1.5), track[2] + Vector2::new(0.5, 2.5)];
        for focal in [FocalFit::Free, FocalFit::Shared, FocalFit::Held] {
            let layout = Layout { n_focal: match focal { FocalFit::Free => 3, FocalFit::Shared => 1, FocalFit::Held => 0 }, focal };
            let (r, jac) = track_term::tests::jacobian_of(&s.projections(), &layout.projection_derivatives(&s), &track).unwrap();
            let reference = track_residuals(&s.projections(), &track).unwrap();
            assert!(r.iter().zip(&reference).all(|(a, b)| (a - b).abs() < 1e-9), "{r:?} against {reference:?}");
            assert!(r.iter().any(|v| v.abs() > 0.1), "the test needs residuals that are not zero");
            for p in 0..layout.len() {
                let h = 1e-6;
                let mut d = DVector::zeros(layout.len());
                d[p] = h;
                let plus = track_residuals(&layout.apply(&s, &d).projections(), &track).unwrap();
                d[p] = -h;
                let minus = track_residuals(&layout.apply(&s, &d).projections(), &track).unwrap();
                for k in 0..6 {
                    let numeric = (plus[k] - minus[k]) / (2.0 * h);
                    let tolerance = 1e-6 * (1.0 + numeric.abs());
                    assert!((numeric - jac[(k, p)]).abs() < tolerance, "{focal:?} residual {k} parameter {p}: {numeric} against {}", jac[(k, p)]);
                }
            }
            assert!(jac.columns(layout.len(), MAX_PARAMETERS - layout.len()).iter().all(|&v| v == 0.0));
        }
    }
}
