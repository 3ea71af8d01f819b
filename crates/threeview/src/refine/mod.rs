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
mod lanes;
mod pair_term;
mod parameters;
mod track_term;

use crate::error::{Error, Result};
use crate::frame::check_points;
use crate::geometry::rotation_maximising_trace;
use crate::lm;
use crate::sampson::sampson;
use crate::views::{Camera, PairMatches, PAIRS};
use nalgebra::{DMatrix, DVector, Dyn, Matrix3, SMatrix, SVector, Vector2, Vector3};
use pair_term::{pair_normal_sums, CentredPair};
use parameters::{Layout, State};
use track_term::{Tracks, MAX_PARAMETERS};

pub use parameters::FocalFit;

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
    let schedule = lm::Schedule { initial: 1e-4, decrease: 0.1, min: 1e-12, increase: 10.0, max: 1e12, max_tries: usize::MAX };
    lm::Options { max_iterations, method: lm::Method::Marquardt { damping: lm::Damping::Scaled { floor: 1e-12 }, schedule } }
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
    let layout = Layout::new(opts.focal);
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
