//! Step 1 of the initialiser: candidate cameras from the F's, each scored on all points.

use super::input::{linked_points, Candidate, InitInput, InitOptions};
use crate::error::{Error, Result};
use crate::points::{LinkedTracks, Reconstruction};
use crate::scale::rescale_from_tracks;
use crate::three_view::{decompose, relative_pose, FocalMode, Options, ThreeViewCameras};
use crate::views::{Camera, PairMatches, PAIRS};
use crate::triangulation::depth;
use nalgebra::{Matrix3, Vector2, Vector3};
use rayon::prelude::*;

/// A candidate that gave cameras: its decomposition (diagnostics) with the candidate's cameras,
/// and the points it was scored on.
#[derive(Debug, Clone)]
pub(super) struct Tried {
    pub score: f64,
    pub label: String,
    pub cameras: ThreeViewCameras,
    pub reconstruction: Reconstruction,
}

/// Every candidate tried, and the best one.
pub(super) struct Search {
    pub candidates: Vec<Candidate>,
    pub tried: Vec<Tried>,
    /// Indices of the best (lowest score) in `candidates` and `tried`.
    pub best_index: usize,
    pub best_tried: usize,
    /// The tracks of the RANSAC inliers, on which every candidate is scored: linked once.
    pub inlier_tracks: LinkedTracks,
}

impl Search {
    fn push(&mut self, outcome: Result<Tried>, label: String) {
        match outcome {
            Ok(t) => {
                let focal = t.reconstruction.cameras.map(|c| c.focal_length);
                self.candidates.push(Candidate { label: t.label.clone(), score: t.score, focal_lengths: Some(focal), failure: None, inlier_matches: None, focal_std: None, cost: None });
                if self.tried.is_empty() || t.score < self.tried[self.best_tried].score {
                    self.best_tried = self.tried.len();
                    self.best_index = self.candidates.len() - 1;
                }
                self.tried.push(t);
            }
            Err(e) => self.candidates.push(Candidate::failed(label, &e)),
        }
    }
}

/// Mean over points of min(e, tau)^2, e the reprojection error after optimal correction; a
/// point that did not converge, or lies behind a camera that sees it (the twisted-pair
/// ambiguity reprojects equally well), counts tau^2.
pub(super) fn score(rec: &Reconstruction, tau: f64) -> f64 {
    if rec.points.is_empty() {
        return f64::INFINITY;
    }
    let sum: f64 = rec
        .points
        .iter()
        .map(|p| {
            let in_front = (0..3).all(|v| p.corrected[v].is_none() || depth(&rec.cameras[v], &p.xyz) > 0.0);
            let e = if p.converged && in_front { p.error_px.min(tau) } else { tau };
            e * e
        })
        .sum();
    sum / rec.points.len() as f64
}

/// Pixel positions of the converged three-view points' observations.
pub(super) fn three_view_tracks(rec: &Reconstruction, keypoints: &[&[[f64; 2]]; 3], converged_only: bool) -> Vec<[[f64; 2]; 3]> {
    rec.tracks
        .keypoints
        .iter()
        .zip(&rec.points)
        .filter(|(ids, p)| ids.iter().all(Option::is_some) && (p.converged || !converged_only))
        .map(|(ids, _)| [0, 1, 2].map(|v| keypoints[v][ids[v].unwrap_or_default()]))
        .collect()
}

fn scored(label: String, cameras: ThreeViewCameras, inlier_tracks: &LinkedTracks, tau: f64) -> Result<Tried> {
    let reconstruction = linked_points(&cameras.cameras, inlier_tracks, false)?;
    Ok(Tried { score: score(&reconstruction, tau), label, cameras, reconstruction })
}

/// The cameras of `from` with camera `free`'s distance from `anchor` refitted on its three-view tracks.
fn rescaled(
    label: String,
    from: &Reconstruction,
    template: &ThreeViewCameras,
    (free, anchor): (usize, usize),
    input: &InitInput<'_>,
    inlier_tracks: &LinkedTracks,
    tau: f64,
) -> Result<Tried> {
    let tracks: Vec<[Vector2<f64>; 3]> =
        three_view_tracks(from, &input.keypoints, true).into_iter().map(|t| t.map(|p| Vector2::new(p[0], p[1]))).collect();
    let (cams, _) = rescale_from_tracks(&from.cameras, free, anchor, &tracks, tau)?;
    scored(label, ThreeViewCameras { cameras: cams, ..template.clone() }, inlier_tracks, tau)
}

/// One weighted decomposition and its rescaled twin: (label, outcome) in order.
fn weighted(
    (label, weights, (free, anchor), focal): &Job,
    input: &InitInput<'_>,
    opts: &InitOptions,
    matches: &[PairMatches<'_>; 3],
    inlier_tracks: &LinkedTracks,
) -> Vec<(String, Result<Tried>)> {
    let tau = opts.score_truncation_px;
    let (weights, free, anchor) = (*weights, *free, *anchor);
    let mut o = Options { focal_mode: *focal, pair_weights: weights, ..Options::default() };
    o.motion.pair_weights = weights.map(|w| if w > 0.0 { w } else { opts.dropped_motion_weight });
    let first = decompose(input.fundamentals, *matches, &input.geometry, &o).and_then(|cams| scored(label.to_string(), cams, inlier_tracks, tau));
    let mut out = Vec::with_capacity(2);
    let second_label = format!("{label}, scale from tracks");
    let second = first.as_ref().map_err(Clone::clone).and_then(|t| rescaled(second_label.clone(), &t.reconstruction, &t.cameras, (free, anchor), input, inlier_tracks, tau));
    let failed_first = first.is_err();
    out.push((label.to_string(), first));
    if !failed_first {
        out.push((second_label, second));
    }
    out
}

/// One decomposition to run: label, pair weights, rescaled camera (free, anchor), focal mode.
type Job = (String, [f64; 3], (usize, usize), FocalMode);

/// Step 1: every candidate, scored; `Err` with the first candidate's error when none gave cameras.
pub(super) fn search(input: &InitInput<'_>, opts: &InitOptions, matches: &[PairMatches<'_>; 3]) -> Result<Search> {
    let f0 = input.geometry.f0;
    let known = matches!(input.focal_mode, FocalMode::Known(_));
    // The decompositions are independent, so run in parallel.
    let mut jobs: Vec<Job> = opts
        .candidate_weights
        .iter()
        .zip(opts.rescaled_camera)
        .map(|(w, rc)| {
            let label = match w.iter().position(|&v| v == 0.0) {
                None => "all pairs".to_string(),
                Some(k) => format!("without pair {}{}", PAIRS[k].0, PAIRS[k].1),
            };
            (if known { format!("{label}, known focal lengths") } else { label }, *w, rc, input.focal_mode)
        })
        .collect();
    if let (Some(prior), false) = (input.focal_prior, known) {
        jobs.push(("focal prior".into(), opts.candidate_weights[0], opts.rescaled_camera[0], FocalMode::Known(prior)));
    }
    let inlier_tracks = LinkedTracks::new(input.keypoints, input.inlier_matches)?;
    let mut s = Search { candidates: Vec::new(), tried: Vec::new(), best_index: 0, best_tried: 0, inlier_tracks };
    let mut first_error: Option<Error> = None;
    let mut run = |s: &mut Search, jobs: &[Job]| {
        let tracks = &s.inlier_tracks;
        let results: Vec<Vec<(String, Result<Tried>)>> =
            jobs.par_iter().map(|job| weighted(job, input, opts, matches, tracks)).collect();
        for (label, outcome) in results.into_iter().flatten() {
            if let Err(e) = &outcome {
                first_error.get_or_insert_with(|| e.clone());
            }
            s.push(outcome, label);
        }
    };
    run(&mut s, &jobs);
    if !known && (s.tried.is_empty() || s.tried[s.best_tried].score > opts.sweep_score) {
        // The F's do not give focal lengths that explain the matches (mutually inconsistent
        // F's, imaginary focal lengths): equal focal lengths over a grid, only the motion from
        // the F's. Bundle adjustment then frees the three focal lengths.
        let sweep: Vec<_> = opts
            .focal_sweep
            .iter()
            .map(|k| (format!("focal sweep f={:.0}", k * f0), opts.candidate_weights[0], opts.rescaled_camera[0], FocalMode::Known([k * f0; 3])))
            .collect();
        run(&mut s, &sweep);
    }
    if s.tried.is_empty() {
        return Err(first_error.unwrap_or_else(|| Error::degenerate("no candidate initialisation")));
    }
    chained(&mut s, input, opts, matches);
    Ok(s)
}

/// The three-view motion (Eqs. 13-20) can itself be pulled by an inconsistent F: the cameras
/// chained from two pairs' own relative poses instead, with the focal lengths of the best
/// candidates and the third camera's distance from the tracks.
fn chained(s: &mut Search, input: &InitInput<'_>, opts: &InitOptions, matches: &[PairMatches<'_>; 3]) {
    let tau = opts.score_truncation_px;
    let mut order: Vec<usize> = (0..s.candidates.len()).filter(|&k| s.candidates[k].score.is_finite()).collect();
    order.sort_by(|&a, &b| s.candidates[a].score.total_cmp(&s.candidates[b].score));
    let mut focal_sets: Vec<[f64; 3]> = Vec::new();
    for k in order {
        if let Some(f) = s.candidates[k].focal_lengths {
            if !focal_sets.contains(&f) {
                focal_sets.push(f);
            }
        }
    }
    focal_sets.truncate(opts.chained_focal_sets);
    let template = s.tried[s.best_tried].cameras.clone();
    let tracks = &s.inlier_tracks;
    // (chain name, (free, anchor) rescaled camera)
    const CHAINS: [(&str, (usize, usize)); 3] = [("01+12", (2, 1)), ("01+02", (2, 0)), ("02+12", (1, 2))];
    let jobs: Vec<([f64; 3], usize)> = focal_sets.iter().flat_map(|f| (0..3).map(move |c| (*f, c))).collect();
    let results: Vec<(String, Result<Tried>)> = jobs
        .par_iter()
        .map(|&(f, c)| {
            let (name, (free, anchor)) = CHAINS[c];
            let label = format!("chained {name}, f=({:.0}, {:.0}, {:.0})", f[0], f[1], f[2]);
            let outcome = chain_cameras(c, &f, input, matches).and_then(|cams| {
                let start = linked_points(&cams, tracks, false)?;
                rescaled(label.clone(), &start, &template, (free, anchor), input, tracks, tau)
            });
            (label, outcome)
        })
        .collect();
    for (label, outcome) in results {
        s.push(outcome, label);
    }
}

/// Cameras placed by two pairs' relative poses: chain 0 = 01 then 12, 1 = 01 and 02 from
/// camera 0, 2 = 02 then 12 backwards.
fn chain_cameras(chain: usize, f: &[f64; 3], input: &InitInput<'_>, matches: &[PairMatches<'_>; 3]) -> Result<[Camera; 3]> {
    let pp = input.geometry.principal_points;
    let pose = |k: usize| -> Result<(Matrix3<f64>, Vector3<f64>)> {
        let (i, j) = PAIRS[k];
        let tv = relative_pose(input.fundamentals[k], matches[k], [pp[i], pp[j]], [f[i], f[j]], input.geometry.f0, (i, j))?;
        Ok((tv.rotation, tv.translation))
    };
    let id = (Matrix3::identity(), Vector3::zeros());
    let poses = match chain {
        0 => {
            let ((r01, t01), (r12, t12)) = (pose(0)?, pose(2)?);
            [id, (r01, t01), (r12 * r01, r12 * t01 + t12)]
        }
        1 => [id, pose(0)?, pose(1)?],
        _ => {
            let ((r02, t02), (r12, t12)) = (pose(1)?, pose(2)?);
            [id, (r12.transpose() * r02, r12.transpose() * (t02 - t12)), (r02, t02)]
        }
    };
    Ok([0, 1, 2].map(|v| Camera { focal_length: f[v], principal_point: pp[v], rotation: poses[v].0, translation: poses[v].1 }))
}
