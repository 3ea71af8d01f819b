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
//!    three-view tracks ([`crate::refine`]), restarted from a grid of focal lengths; the
//!    refinement of lowest cost over all matches and tracks wins, then is refined once more
//!    with the tracks that transfer matching ([`transfer`]) completes.
//! 3. [`verdict`]: whether the result can be trusted, in plain words.
//!
//! The reasons for each step and the measurements behind each constant are in
//! `docs/architecture.md` and `docs/reliability.md`; the constants are [`InitOptions`].

mod candidates;
mod input;
mod select;
pub mod transfer;
mod verdict;

use crate::error::Result;
use crate::motion::SignRule;
use crate::points::Reconstruction;
use crate::three_view::{decompose, Options, ThreeViewCameras};
use crate::views::PairMatches;
use input::{linked_points, pair_points, points, validate};

pub use input::{Candidate, Descriptors, InitInput, InitMode, InitOptions, VerdictThresholds};
pub use verdict::Verdict;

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

