//! Step 2 of the initialiser: the best candidates refined jointly on the matches and tracks,
//! restarted from a focal grid; the lowest cost wins, then one more refinement with the
//! tracks that transfer matching completes.

use super::candidates::{score, three_view_tracks, Search};
use super::transfer::transfer_matches;
use super::input::{linked_points, pair_points, points, Candidate, Descriptors, InitInput, InitOptions};
use crate::refine::{refine_on_matches, EpipolarFit, EpipolarOptions, FocalFit, FocalPrior};
use crate::error::Result;
use crate::points::LinkedTracks;
use crate::three_view::{FocalMode, ThreeViewCameras};
use crate::views::{Camera, PairMatches, PairPixels};
use rayon::prelude::*;
use std::collections::HashSet;

/// A refinement that won: its index in the candidates, cameras and inliers per pair.
#[derive(Debug, Clone)]
pub(super) struct Refined {
    pub index: usize,
    pub cameras: ThreeViewCameras,
    pub inliers: [Vec<[usize; 2]>; 3],
}

/// The focal lengths the refinements fit: held when known, one shared for one camera.
fn focal_fit(mode: FocalMode) -> FocalFit {
    match mode {
        FocalMode::Known(_) => FocalFit::Held,
        FocalMode::Free => FocalFit::Free,
        FocalMode::EqualMinimise | FocalMode::EqualProject => FocalFit::Shared,
    }
}

/// The matches every refinement fits, and which of them are each pair's RANSAC inliers.
struct Problem {
    every: [Vec<[usize; 2]>; 3],
    pts: [PairPixels; 3],
    initial: [Vec<bool>; 3],
    tracks: Vec<[[f64; 2]; 3]>,
    options: EpipolarOptions,
}

impl Problem {
    fn new(input: &InitInput<'_>, opts: &InitOptions, every: [Vec<[usize; 2]>; 3], chosen: &[&[[usize; 2]]; 3], tracks: Vec<[[f64; 2]; 3]>) -> Self {
        let refs = [&every[0][..], &every[1][..], &every[2][..]];
        let pts = pair_points(&input.keypoints, &refs);
        let initial = [0, 1, 2].map(|k| rows_in(&every[k], chosen[k]));
        let focal_prior = match (input.focal_prior, input.focal_mode) {
            (Some(focal), m) if !matches!(m, FocalMode::Known(_)) => Some(FocalPrior { focal, log_sigma: opts.focal_prior_log_sigma }),
            _ => None,
        };
        let options = EpipolarOptions { focal: focal_fit(input.focal_mode), inlier_px: opts.inlier_px, focal_prior, ..EpipolarOptions::default() };
        Problem { every, pts, initial, tracks, options }
    }

    fn fit(&self, start: &[Camera; 3], focal: FocalFit, inliers: &[Vec<bool>; 3]) -> Result<EpipolarFit> {
        let pm = |k: usize| PairMatches { points_i: &self.pts[k].0, points_j: &self.pts[k].1 };
        refine_on_matches(start, &[pm(0), pm(1), pm(2)], Some(inliers), &self.tracks, &EpipolarOptions { focal, ..self.options })
    }

    /// The restarts from `starts`: one shared focal length first, then (unless the problem fits
    /// one) three. Starts whose shared fits end at one minimum (`same_minimum`) are one start
    /// for the three-focal fit, which runs once for them.
    fn restarts(&self, starts: &[[Camera; 3]]) -> Vec<Result<EpipolarFit>> {
        let shared: Vec<Result<EpipolarFit>> = starts.par_iter().map(|s| self.fit(s, FocalFit::Shared, &self.initial)).collect();
        if self.options.focal == FocalFit::Shared {
            return shared;
        }
        // Each start's slot among the distinct minima, which are the first start to reach each.
        let (mut distinct, mut slot) = (Vec::<usize>::new(), Vec::with_capacity(shared.len()));
        for fit in &shared {
            let same = |&&r: &&usize| matches!((fit, &shared[r]), (Ok(a), Ok(b)) if same_minimum(a, b));
            slot.push(distinct.iter().position(|r| same(&r)).unwrap_or_else(|| {
                distinct.push(slot.len());
                distinct.len() - 1
            }));
        }
        let free: Vec<Result<EpipolarFit>> = distinct
            .par_iter()
            .map(|&k| shared[k].as_ref().map_err(Clone::clone).and_then(|s| self.fit(&s.cameras, FocalFit::Free, &s.inliers)))
            .collect();
        slot.iter().map(|&s| free[s].clone()).collect()
    }

    fn selected(&self, flags: &[Vec<bool>; 3]) -> [Vec<[usize; 2]>; 3] {
        [0, 1, 2].map(|k| self.every[k].iter().zip(&flags[k]).filter(|(_, &f)| f).map(|(m, _)| *m).collect())
    }
}

/// Relative focal difference below which two fits of the same matches, with the same inliers,
/// are at one minimum: far below the focal lengths' statistical spread (~1e-3 on Strecha), far
/// above where the Levenberg-Marquardt stopping rule leaves them (the five restarts of fountain
/// 0-1-2 end within 1e-12 of each other).
const SAME_MINIMUM_FOCAL: f64 = 1e-6;

fn same_minimum(a: &EpipolarFit, b: &EpipolarFit) -> bool {
    a.inliers == b.inliers && a.cameras.iter().zip(&b.cameras).all(|(x, y)| (x.focal_length / y.focal_length - 1.0).abs() < SAME_MINIMUM_FOCAL)
}

/// Which rows of `rows` also occur in `subset`.
fn rows_in(rows: &[[usize; 2]], subset: &[[usize; 2]]) -> Vec<bool> {
    let set: HashSet<[usize; 2]> = subset.iter().copied().collect();
    rows.iter().map(|r| set.contains(r)).collect()
}

/// Records a refinement as a candidate (scored like every candidate, on the RANSAC inliers);
/// returns its cost and cameras when it succeeded.
fn record(
    candidates: &mut Vec<Candidate>,
    name: String,
    template: &ThreeViewCameras,
    fit: Result<EpipolarFit>,
    problem: &Problem,
    inlier_tracks: &LinkedTracks,
    tau: f64,
) -> Option<(f64, Refined)> {
    let outcome = fit.and_then(|fit| {
        let cameras = ThreeViewCameras { cameras: fit.cameras, ..template.clone() };
        let rec = linked_points(&cameras.cameras, inlier_tracks, false)?;
        Ok((fit, cameras, score(&rec, tau)))
    });
    match outcome {
        Err(e) => {
            candidates.push(Candidate::failed(name, &e));
            None
        }
        Ok((fit, cameras, s)) => {
            let inliers = problem.selected(&fit.inliers);
            candidates.push(Candidate {
                label: name,
                score: s,
                focal_lengths: Some(fit.cameras.map(|c| c.focal_length)),
                failure: None,
                inlier_matches: Some(inliers.clone()),
                focal_std: Some(fit.focal_std),
                cost: Some(fit.cost),
            });
            fit.cost.is_finite().then(|| (fit.cost, Refined { index: candidates.len() - 1, cameras, inliers }))
        }
    }
}

/// The `refined_candidates` best candidates (distinct focal lengths) refined on the matches,
/// then restarts from `focal_starts` x f0 with the motion of the lowest-cost refinement (not
/// with held focal lengths). All share one objective (the same matches and tracks), so the
/// lowest cost wins. `None` when every refinement failed.
pub(super) fn refine_best(input: &InitInput<'_>, opts: &InitOptions, search: &mut Search) -> Result<Option<Refined>> {
    let tau = opts.score_truncation_px;
    let mut order: Vec<usize> = (0..search.tried.len()).filter(|&k| search.tried[k].score.is_finite()).collect();
    order.sort_by(|&a, &b| search.tried[a].score.total_cmp(&search.tried[b].score));
    let (mut seen, mut picked) = (Vec::<[i64; 3]>::new(), Vec::new());
    for k in order {
        // Focal lengths equal to 1e-3 px are one start.
        let key = search.tried[k].cameras.cameras.map(|c| (c.focal_length * 1e3).round() as i64);
        if !seen.contains(&key) {
            seen.push(key);
            picked.push(k);
        }
        if picked.len() == opts.refined_candidates {
            break;
        }
    }
    let Some(&first) = picked.first() else { return Ok(None) };
    let every = input.matches.unwrap_or(input.inlier_matches).map(<[[usize; 2]]>::to_vec);
    // The three-view tracks of the F inliers: the same for every refinement, so that their
    // costs are of one objective.
    let tracks = three_view_tracks(&search.tried[first].reconstruction, &input.keypoints, false);
    let problem = Problem::new(input, opts, every, &input.inlier_matches, tracks);
    let fits: Vec<Result<EpipolarFit>> =
        picked.par_iter().map(|&k| problem.fit(&search.tried[k].cameras.cameras, problem.options.focal, &problem.initial)).collect();
    let mut best: Option<(f64, Refined)> = None;
    let keep = |candidate: Option<(f64, Refined)>, best: &mut Option<(f64, Refined)>| {
        if let Some((cost, r)) = candidate {
            if best.as_ref().is_none_or(|(b, _)| cost < *b) {
                *best = Some((cost, r));
            }
        }
    };
    for (&k, fit) in picked.iter().zip(fits) {
        let template = search.tried[k].cameras.clone();
        let name = format!("{}, refined on matches", search.tried[k].label);
        keep(record(&mut search.candidates, name, &template, fit, &problem, &search.inlier_tracks, tau), &mut best);
    }
    if let (Some((_, winner)), false) = (&best, problem.options.focal == FocalFit::Held) {
        // The restarts take the winner's motion (its cameras are the fit's).
        let template = winner.cameras.clone();
        let f0 = input.geometry.f0;
        let starts: Vec<[Camera; 3]> =
            opts.focal_starts.iter().map(|k| template.cameras.map(|c| Camera { focal_length: k * f0, ..c })).collect();
        let fits = problem.restarts(&starts);
        for (k, fit) in opts.focal_starts.iter().zip(fits) {
            let name = format!("focal start {:.0}, refined on matches", k * f0);
            keep(record(&mut search.candidates, name, &template, fit, &problem, &search.inlier_tracks, tau), &mut best);
        }
    }
    Ok(best.map(|(_, r)| r))
}

/// The chosen refinement refined once more on its inliers completed by transfer matching
/// (more three-view tracks, which fix what pairwise matches leave weak). Recorded in
/// `candidates`; `None` when nothing was added or the refinement failed.
pub(super) fn refine_with_transfer(
    input: &InitInput<'_>,
    opts: &InitOptions,
    candidates: &mut Vec<Candidate>,
    inlier_tracks: &LinkedTracks,
    chosen: &Refined,
    descriptors: [Descriptors<'_>; 3],
) -> Result<Option<Refined>> {
    let refs = [&chosen.inliers[0][..], &chosen.inliers[1][..], &chosen.inliers[2][..]];
    let matches = input.matches.unwrap_or(input.inlier_matches);
    let added = transfer_matches(&chosen.cameras.cameras, &input.keypoints, &descriptors, &refs, opts.inlier_px)?;
    // Added matches that the matcher also found (the refinement rejected them) are not repeated.
    let added: [Vec<[usize; 2]>; 3] = [0, 1, 2].map(|k| {
        let given: HashSet<[usize; 2]> = matches[k].iter().copied().collect();
        added[k].iter().copied().filter(|m| !given.contains(m)).collect()
    });
    if added.iter().all(Vec::is_empty) {
        return Ok(None);
    }
    let name = format!("{}, with transfer tracks", candidates[chosen.index].label);
    let every = [0, 1, 2].map(|k| [matches[k], &added[k][..]].concat());
    let completed = [0, 1, 2].map(|k| [&chosen.inliers[k][..], &added[k][..]].concat());
    let completed_refs = [&completed[0][..], &completed[1][..], &completed[2][..]];
    let tracks = match points(&chosen.cameras.cameras, input, &completed_refs, false) {
        Ok(rec) => three_view_tracks(&rec, &input.keypoints, false),
        Err(e) => {
            candidates.push(Candidate::failed(name, &e));
            return Ok(None);
        }
    };
    let problem = Problem::new(input, opts, every, &completed_refs, tracks);
    let fit = problem.fit(&chosen.cameras.cameras, problem.options.focal, &problem.initial);
    Ok(record(candidates, name, &chosen.cameras, fit, &problem, inlier_tracks, opts.score_truncation_px).map(|(_, r)| r))
}
