//! What the initialiser reads and what it is told: the input triplet, every constant (its
//! options, the verdict's thresholds), the candidates it reports, the input's validation and
//! the points of its keypoints under given cameras. The floor below the initialiser's steps,
//! which all read it.

use crate::error::{Error, Result};
use crate::frame::check_points;
use crate::points::{reconstruct_linked, reconstruct_points, LinkedTracks, PointOptions, Reconstruction};
use crate::three_view::{FocalMode, ImageGeometry};
use crate::views::{Camera, PairPixels, PAIRS};
use nalgebra::Matrix3;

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
    /// ([`crate::refine::EpipolarFit::cost`]), by which the refinements compete. The final
    /// "with transfer tracks" refinement has more matches and tracks: another objective.
    pub cost: Option<f64>,
}

impl Candidate {
    pub(super) fn failed(label: String, err: &Error) -> Self {
        Candidate { label, score: f64::INFINITY, focal_lengths: None, failure: Some(err.to_string()), inlier_matches: None, focal_std: None, cost: None }
    }
}

/// Thresholds of the verdict (step 3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VerdictThresholds {
    /// Best score (px^2) above which the initialisation does not explain the matches (RMS ~1 px).
    pub reliable_score: f64,
    /// Fewer three-view tracks leave the joint refinement with little three-view evidence (and
    /// leave the baseline ratio of nearly collinear centres to the F's).
    pub min_tracks: usize,
    /// A three-view track disagrees when it reprojects farther than this (pixels) ...
    pub track_outlier_px: f64,
    /// ... and above this fraction of disagreeing tracks the views are not consistent with one
    /// set of cameras (on the Strecha triplets that are right: at most 1.2 % on fountain-P11
    /// and Herz-Jesus-P8, 5.1 % on castle-P19).
    pub track_disagreement: f64,
    /// Relative standard deviation of a focal length above which it is not determined.
    pub focal_std: f64,
    /// A pair whose RANSAC inliers the refined cameras keep less of disagrees with the other
    /// two (on the Strecha triplets that are right: at least 0.87).
    pub pair_kept: f64,
    /// Candidates scoring within this factor of the best explain the matches as well.
    pub equally_good: f64,
    /// Relative spread of the focal lengths among equally good candidates above which the
    /// focal lengths are not determined by the data.
    pub focal_ambiguity: f64,
    /// Plausible focal lengths, as multiples of f0 (the image size): outside, no camera.
    pub focal_range: (f64, f64),
}

impl Default for VerdictThresholds {
    fn default() -> Self {
        VerdictThresholds {
            reliable_score: 1.0,
            min_tracks: 50,
            track_outlier_px: 2.0,
            track_disagreement: 0.06,
            focal_std: 0.05,
            pair_kept: 0.85,
            equally_good: 1.5,
            focal_ambiguity: 0.05,
            focal_range: (0.05, 50.0),
        }
    }
}

/// Pixel positions of each pair's matches.
pub(super) fn pair_points(kp: &[&[[f64; 2]]; 3], m: &[&[[usize; 2]]; 3]) -> [PairPixels; 3] {
    [0, 1, 2].map(|k| {
        let (i, j) = PAIRS[k];
        (m[k].iter().map(|r| kp[i][r[0]]).collect(), m[k].iter().map(|r| kp[j][r[1]]).collect())
    })
}

/// Points of the pairs' `matches` under `cameras`; `uncorrected_error` only for the returned cloud.
pub(super) fn points(cameras: &[Camera; 3], input: &InitInput<'_>, matches: &[&[[usize; 2]]; 3], uncorrected_error: bool) -> Result<Reconstruction> {
    reconstruct_points(cameras, input.keypoints, *matches, &point_options(uncorrected_error))
}

/// `points` of tracks linked once (the RANSAC inliers every candidate is scored on).
pub(super) fn linked_points(cameras: &[Camera; 3], tracks: &LinkedTracks, uncorrected_error: bool) -> Result<Reconstruction> {
    reconstruct_linked(cameras, tracks, &point_options(uncorrected_error))
}

fn point_options(uncorrected_error: bool) -> PointOptions {
    PointOptions { parallel: true, resolve_mirror: true, uncorrected_error }
}

pub(super) fn validate(input: &InitInput<'_>, opts: &InitOptions) -> Result<()> {
    for (v, k) in input.keypoints.iter().enumerate() {
        check_points(k, &format!("keypoints{v}"))?;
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
