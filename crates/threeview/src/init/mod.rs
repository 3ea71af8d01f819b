//! The robust three-view initialiser: from the three F's, the keypoints and the pairwise
//! matches of real images to the three cameras, their points, every candidate tried and one
//! verdict with its reasons.
//!
//! The paper's decomposition (Secs. 3-7) assumes three mutually consistent F's. On real images
//! one F (typically of a near-fixating pair, whose epipoles are ill-determined) is often
//! inconsistent with the other two and pulls all three focal lengths of Eq. (5). So:
//! 1. [`candidates`]: the decomposition with equal pair weights and with each pair left out,
//!    each also with the free camera's distance refitted on the three-view tracks; the cameras
//!    chained from two pairs' own relative poses; a focal prior or sweep when given or needed.
//!    Each is scored by the truncated reprojection error of all points after optimal
//!    correction and triangulation.
//! 2. [`select`]: the best candidates refined jointly on the matches of all three pairs and the
//!    three-view tracks ([`crate::epipolar`]), restarted from a grid of focal lengths; the
//!    refinement of lowest cost over all matches and tracks wins, then is refined once more
//!    with the tracks that transfer matching ([`transfer`]) completes.
//! 3. [`verdict`]: whether the result can be trusted, in plain words.
//!
//! The reasons for each step and the measurements behind each constant are in
//! `docs/architecture.md` and `docs/reliability.md`; the constants are [`InitOptions`].

mod candidates;
mod select;
pub mod transfer;
mod verdict;

use crate::error::{Error, Result};
use crate::points::{reconstruct_linked, reconstruct_points, LinkedTracks, PointOptions, Reconstruction};
use crate::three_view::{decompose, FocalMode, ImageGeometry, Options, PairMatches, PairPixels, ThreeViewCameras, PAIRS};
use crate::motion::SignRule;
use nalgebra::Matrix3;

pub use verdict::{Verdict, VerdictThresholds};

/// Which initialiser runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum InitMode {
    /// Candidates, joint refinement with restarts, transfer tracks (this module).
    #[default]
    Robust,
    /// The paper's method exactly: Eq. (5) with equal weights and sign Rules 1-2.
    Paper,
}

/// The constants of the robust initialiser (the defaults are the measured choices).
#[derive(Debug, Clone, PartialEq)]
pub struct InitOptions {
    pub mode: InitMode,
    /// Pair weights (01, 02, 12) of Eq. (5) tried as candidates: the paper's, and each pair
    /// left out (one inconsistent F pulls all three focal lengths).
    pub candidate_weights: [[f64; 3]; 4],
    /// Weight of a left-out pair in Eqs. (14), (16): without it |t2|/|t1| is undetermined.
    pub dropped_motion_weight: f64,
    /// (free, anchor) camera whose distance the tracks refit for each weight candidate: the
    /// camera the left-out pair would have placed, along the baseline of the pair kept.
    pub rescaled_camera: [(usize, usize); 4],
    /// A candidate's score counts each point min(e, tau)^2 with tau this (pixels).
    pub score_truncation_px: f64,
    /// Equal focal lengths (x f0) tried when no candidate explains the matches.
    pub focal_sweep: Vec<f64>,
    /// A best score above this (px^2) triggers the sweep.
    pub sweep_score: f64,
    /// How many of the best focal-length sets the chained-pose candidates are tried with.
    pub chained_focal_sets: usize,
    /// How many of the best candidates (distinct focal lengths) are refined on the matches.
    pub refined_candidates: usize,
    /// Equal focal lengths (x f0) from which the refinement restarts with the best motion.
    pub focal_starts: Vec<f64>,
    /// Standard deviation of the log-focal prior in the refinements when a prior is given.
    pub focal_prior_log_sigma: f64,
    /// Sampson threshold (pixels) of the refinements' inlier reselection.
    pub inlier_px: f64,
    /// Refine the best candidates jointly on the matches (off: the best candidate as it is).
    pub refine: bool,
    pub verdict: VerdictThresholds,
}

impl Default for InitOptions {
    fn default() -> Self {
        InitOptions {
            mode: InitMode::Robust,
            candidate_weights: [[1.0, 1.0, 1.0], [0.0, 1.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 0.0]],
            dropped_motion_weight: 1e-3,
            rescaled_camera: [(2, 1), (1, 2), (2, 1), (2, 0)],
            score_truncation_px: 4.0,
            // f0 * 2^(k/4), k = -4..4: 0.5 to 2 f0.
            focal_sweep: (-4..=4).map(|k| 2f64.powf(k as f64 / 4.0)).collect(),
            sweep_score: 2.0,
            chained_focal_sets: 3,
            refined_candidates: 3,
            // On castle-P19 the candidates' focal lengths can all lie in a wrong basin of the
            // refinement's cost (castle 6-8-10: 61 % off) that one of these starts leaves.
            focal_starts: vec![0.7, 0.85, 1.0, 1.2, 1.4],
            focal_prior_log_sigma: 0.5,
            inlier_px: 1.0,
            refine: true,
            verdict: VerdictThresholds::default(),
        }
    }
}

/// SIFT-like descriptors of one image: `data` holds `dim` floats per keypoint, row-major.
#[derive(Debug, Clone, Copy)]
pub struct Descriptors<'a> {
    pub data: &'a [f32],
    pub dim: usize,
}

/// Everything the initialiser reads: one image triplet's matching result.
#[derive(Debug, Clone, Copy)]
pub struct InitInput<'a> {
    /// F of the pairs (0,1), (0,2), (1,2), OpenCV convention `x_j^T F_ij x_i = 0`.
    pub fundamentals: [&'a Matrix3<f64>; 3],
    /// Keypoints of the three images, pixels.
    pub keypoints: [&'a [[f64; 2]]; 3],
    /// Each pair's RANSAC inliers, as (keypoint in i, keypoint in j).
    pub inlier_matches: [&'a [[usize; 2]]; 3],
    /// Every match of each pair (the refinements reselect their inliers from them); `None`:
    /// the inliers.
    pub matches: Option<[&'a [[usize; 2]]; 3]>,
    /// Descriptors for transfer matching; `None`: no transfer step.
    pub descriptors: Option<[Descriptors<'a>; 3]>,
    pub geometry: ImageGeometry,
    /// `Free`, or `EqualProject` / `EqualMinimise` for one camera (the refinement then fits one
    /// shared focal length), or `Known` (calibrated: held everywhere).
    pub focal_mode: FocalMode,
    /// Approximate focal lengths (pixels): extra candidates and a weak prior in the refinements.
    pub focal_prior: Option<[f64; 3]>,
}

/// One candidate initialisation and how well it explains the matches.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub label: String,
    /// Mean truncated squared reprojection error per point (px^2); infinite when it failed.
    pub score: f64,
    pub focal_lengths: Option<[f64; 3]>,
    /// Why the candidate failed.
    pub failure: Option<String>,
    /// For a refinement: its inliers per pair (keypoint index pairs).
    pub inlier_matches: Option<[Vec<[usize; 2]>; 3]>,
    /// For a refinement: relative standard deviations of the focal lengths.
    pub focal_std: Option<[f64; 3]>,
    /// For a refinement: its robust cost over every match and three-view track
    /// ([`crate::epipolar::EpipolarFit::cost`]), by which the refinements compete. The final
    /// "with transfer tracks" refinement has more matches and tracks: another objective.
    pub cost: Option<f64>,
}

impl Candidate {
    fn failed(label: String, err: &Error) -> Self {
        Candidate { label, score: f64::INFINITY, focal_lengths: None, failure: Some(err.to_string()), inlier_matches: None, focal_std: None, cost: None }
    }
}

/// The initialiser's result.
#[derive(Debug, Clone)]
pub struct Initialisation {
    /// The chosen cameras (camera 0 = world, |C1| = 1) with the diagnostics of the
    /// decomposition they came from.
    pub cameras: ThreeViewCameras,
    /// Points of all three pairs from the chosen inliers.
    pub reconstruction: Reconstruction,
    /// Every candidate tried, in order (empty for the paper's method).
    pub candidates: Vec<Candidate>,
    /// Index of the chosen candidate (`None` for the paper's method).
    pub chosen: Option<usize>,
    pub verdict: Verdict,
}

/// The one entry point: cameras, points, candidates and verdict of one triplet.
pub fn initialise(input: &InitInput<'_>, opts: &InitOptions) -> Result<Initialisation> {
    validate(input, opts)?;
    let pairs_pts = pair_points(&input.keypoints, &input.inlier_matches);
    let pm = |k: usize| PairMatches { points_i: &pairs_pts[k].0, points_j: &pairs_pts[k].1 };
    let matches = [pm(0), pm(1), pm(2)];
    if opts.mode == InitMode::Paper {
        let mut o = Options { focal_mode: input.focal_mode, ..Options::default() };
        o.motion.sign_rule = SignRule::Paper;
        o.focal.multi_start = false;
        let cameras = decompose(input.fundamentals, matches, &input.geometry, &o)?;
        let reconstruction = points(&cameras.cameras, input, &input.inlier_matches, true)?;
        let verdict = Verdict::of_decomposition(&cameras);
        return Ok(Initialisation { cameras, reconstruction, candidates: Vec::new(), chosen: None, verdict });
    }
    let mut search = candidates::search(input, opts, &matches)?;
    let mut chosen = search.best_index;
    let mut cameras = search.tried[search.best_tried].cameras.clone();
    let mut inliers: Option<[Vec<[usize; 2]>; 3]> = None;
    if opts.refine {
        if let Some(mut refined) = select::refine_best(input, opts, &mut search)? {
            if let Some(descriptors) = input.descriptors {
                if let Some(polished) = select::refine_with_transfer(input, opts, &mut search.candidates, &search.inlier_tracks, &refined, descriptors)? {
                    refined = polished;
                }
            }
            (chosen, cameras, inliers) = (refined.index, refined.cameras, Some(refined.inliers));
        }
    }
    let reconstruction = match &inliers {
        Some(m) => points(&cameras.cameras, input, &[&m[0][..], &m[1][..], &m[2][..]], true)?,
        None => linked_points(&cameras.cameras, &search.inlier_tracks, true)?,
    };
    let verdict = Verdict::of_initialisation(&cameras, &search.candidates, chosen, &reconstruction, &input.inlier_matches, input, &opts.verdict);
    Ok(Initialisation { cameras, reconstruction, candidates: search.candidates, chosen: Some(chosen), verdict })
}

/// Pixel positions of each pair's matches.
fn pair_points(kp: &[&[[f64; 2]]; 3], m: &[&[[usize; 2]]; 3]) -> [PairPixels; 3] {
    [0, 1, 2].map(|k| {
        let (i, j) = PAIRS[k];
        (m[k].iter().map(|r| kp[i][r[0]]).collect(), m[k].iter().map(|r| kp[j][r[1]]).collect())
    })
}

/// Points of the pairs' `matches` under `cameras`; `uncorrected_error` only for the returned cloud.
fn points(cameras: &[crate::Camera; 3], input: &InitInput<'_>, matches: &[&[[usize; 2]]; 3], uncorrected_error: bool) -> Result<Reconstruction> {
    reconstruct_points(cameras, input.keypoints, *matches, &point_options(uncorrected_error))
}

/// `points` of tracks linked once (the RANSAC inliers every candidate is scored on).
fn linked_points(cameras: &[crate::Camera; 3], tracks: &LinkedTracks, uncorrected_error: bool) -> Result<Reconstruction> {
    reconstruct_linked(cameras, tracks, &point_options(uncorrected_error))
}

fn point_options(uncorrected_error: bool) -> PointOptions {
    PointOptions { parallel: true, resolve_mirror: true, uncorrected_error }
}

fn validate(input: &InitInput<'_>, opts: &InitOptions) -> Result<()> {
    for (v, k) in input.keypoints.iter().enumerate() {
        crate::frame::check_points(k, &format!("keypoints{v}"))?;
    }
    let lists = [Some(input.inlier_matches), input.matches];
    for (which, list) in ["inlier_matches", "matches"].iter().zip(lists) {
        let Some(list) = list else { continue };
        for (k, &(i, j)) in PAIRS.iter().enumerate() {
            if let Some(r) = list[k].iter().find(|r| r[0] >= input.keypoints[i].len() || r[1] >= input.keypoints[j].len()) {
                return Err(Error::invalid(
                    format!("{which}{i}{j}"),
                    format!("match {r:?} refers to a keypoint beyond the {} and {} keypoints of images {i} and {j}", input.keypoints[i].len(), input.keypoints[j].len()),
                ));
            }
        }
    }
    if let Some(d) = input.descriptors {
        for (v, di) in d.iter().enumerate() {
            if di.dim == 0 || di.data.len() != di.dim * input.keypoints[v].len() {
                return Err(Error::invalid(format!("descriptors{v}"), format!("need {} rows of {} values (one per keypoint)", input.keypoints[v].len(), di.dim)));
            }
            if d[0].dim != di.dim {
                return Err(Error::invalid(format!("descriptors{v}"), format!("have {} values per row, descriptors0 {}", di.dim, d[0].dim)));
            }
            if !di.data.iter().all(|x| x.is_finite()) {
                return Err(Error::invalid(format!("descriptors{v}"), "contain NaN or infinity"));
            }
        }
    }
    for (name, f) in [("focal_prior", input.focal_prior), ("focal_lengths", if let FocalMode::Known(f) = input.focal_mode { Some(f) } else { None })] {
        if let Some(f) = f {
            if !f.iter().all(|v| v.is_finite() && *v > 0.0) {
                return Err(Error::invalid(name, format!("must be positive and finite, got {f:?}")));
            }
        }
    }
    if !(opts.inlier_px.is_finite() && opts.inlier_px > 0.0) {
        return Err(Error::invalid("inlier_px", format!("must be positive and finite, got {}", opts.inlier_px)));
    }
    if !(opts.score_truncation_px.is_finite() && opts.score_truncation_px > 0.0) {
        return Err(Error::invalid("score_truncation_px", format!("must be positive and finite, got {}", opts.score_truncation_px)));
    }
    if opts.focal_sweep.iter().chain(&opts.focal_starts).any(|k| !(k.is_finite() && *k > 0.0)) {
        return Err(Error::invalid("focal_sweep, focal_starts", "factors must be positive and finite"));
    }
    Ok(())
}
