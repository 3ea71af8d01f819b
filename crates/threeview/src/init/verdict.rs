//! Step 3 of the initialiser: one verdict, whether the result can be trusted, with its reasons
//! in plain words. Thresholds and the measurements behind them: `docs/reliability.md`.

use super::input::{Candidate, InitInput, VerdictThresholds};
use crate::points::Reconstruction;
use crate::reliability::Warning;
use crate::three_view::ThreeViewCameras;
use crate::views::PAIRS;
use std::collections::HashSet;

/// Whether the initialisation can be trusted, and why not.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Verdict {
    pub reliable: bool,
    /// Plain-word reasons (empty when reliable): the decomposition's warnings first.
    pub reasons: Vec<String>,
}

/// A fraction as a percentage a person reads: "12%", never hundreds of digits.
fn percent(x: f64) -> String {
    if !x.is_finite() {
        "an unbounded amount".into()
    } else if x >= 10.0 {
        "more than 1000%".into()
    } else {
        format!("{:.0}%", 100.0 * x)
    }
}

impl Verdict {
    fn from_reasons(reasons: Vec<String>) -> Self {
        Verdict { reliable: reasons.is_empty(), reasons }
    }

    /// The paper's method: the decomposition's own warnings.
    pub(super) fn of_decomposition(cams: &ThreeViewCameras) -> Self {
        Verdict::from_reasons(cams.warnings.iter().map(|w| w.to_string()).collect())
    }

    pub(super) fn of_initialisation(
        cams: &ThreeViewCameras,
        candidates: &[Candidate],
        chosen: usize,
        rec: &Reconstruction,
        ransac_inliers: &[&[[usize; 2]]; 3],
        input: &InitInput<'_>,
        t: &VerdictThresholds,
    ) -> Self {
        let c = &candidates[chosen];
        let three: Vec<usize> = (0..rec.points.len()).filter(|&k| rec.tracks.keypoints[k].iter().all(Option::is_some)).collect();
        let disagreeing = if three.is_empty() {
            1.0
        } else {
            three.iter().filter(|&&k| !rec.points[k].converged || rec.points[k].error_px > t.track_outlier_px).count() as f64 / three.len() as f64
        };
        // Collinear centres leave the ratio of the baselines undetermined by the three F's (the
        // decomposition's Eqs. 14-16), not by three-view tracks, which fix it for any centres
        // the points are not on the line of. A refinement (it fits the tracks) on enough tracks
        // that agree has its ratio from them, so the warning is about its start, not about it.
        let ratio_from_tracks = c.inlier_matches.is_some() && three.len() >= t.min_tracks && disagreeing <= t.track_disagreement;
        let mut reasons: Vec<String> = cams
            .warnings
            .iter()
            .filter(|w| !(ratio_from_tracks && matches!(w, Warning::CollinearCentres { .. })))
            .map(|w| w.to_string())
            .collect();
        let f0 = input.geometry.f0;
        for (v, c) in cams.cameras.iter().enumerate() {
            let r = c.focal_length / f0;
            if !(r >= t.focal_range.0 && r <= t.focal_range.1) {
                reasons.push(format!(
                    "camera {v}'s focal length ({:.3e} px) is outside {}-{} x the image size: no plausible camera",
                    c.focal_length, t.focal_range.0, t.focal_range.1
                ));
            }
        }
        if three.len() < t.min_tracks {
            reasons.push(format!("only {} points are seen in all three images: the three views barely constrain each other", three.len()));
        } else if disagreeing > t.track_disagreement {
            reasons.push(format!(
                "{} of the points seen in all three images reproject more than {} px away: the three views do not agree on one set of cameras",
                percent(disagreeing),
                t.track_outlier_px
            ));
        }
        let found: Vec<&Candidate> = candidates.iter().filter(|c| c.score.is_finite()).collect();
        let Some(best) = found.iter().map(|c| c.score).min_by(f64::total_cmp) else { return Verdict::from_reasons(reasons) };
        if c.label.starts_with("focal sweep") {
            reasons.push("the focal lengths come from a sweep, not from the fundamental matrices".into());
        }
        if let Some(after) = &c.inlier_matches {
            for (k, &(i, j)) in PAIRS.iter().enumerate() {
                let before = ransac_inliers[k];
                let kept_set: HashSet<&[usize; 2]> = after[k].iter().collect();
                let kept = if before.is_empty() { 1.0 } else { before.iter().filter(|m| kept_set.contains(m)).count() as f64 / before.len() as f64 };
                if kept < t.pair_kept {
                    reasons.push(format!(
                        "the refined cameras keep only {} of pair {i}-{j}'s own inliers: its fundamental matrix disagrees with the other two",
                        percent(kept)
                    ));
                }
            }
        }
        if let Some(std) = c.focal_std {
            let worst = std.iter().copied().fold(0.0, |a: f64, b| if b.is_nan() { f64::INFINITY } else { a.max(b) });
            if !(worst <= t.focal_std) {
                reasons.push(if worst.is_finite() {
                    format!("the matches determine the focal lengths only to +-{}", percent(worst))
                } else {
                    "the matches do not determine the focal lengths".into()
                });
            }
        }
        if c.score > t.reliable_score {
            reasons.push(format!("the initialisation leaves a truncated RMS reprojection error of {:.2} px", c.score.sqrt()));
        }
        let near: Vec<[f64; 3]> = candidates
            .iter()
            .enumerate()
            .filter(|(k, x)| x.score.is_finite() && (x.score <= t.equally_good * best + 1e-12 || *k == chosen))
            .filter_map(|(_, x)| x.focal_lengths)
            .collect();
        let spread = if near.is_empty() {
            0.0
        } else {
            (0..3)
            .map(|v| {
                let mut f: Vec<f64> = near.iter().map(|x| x[v]).collect();
                f.sort_by(f64::total_cmp);
                let n = f.len();
                let median = if n % 2 == 1 { f[n / 2] } else { 0.5 * (f[n / 2 - 1] + f[n / 2]) };
                (f[n - 1] - f[0]) / median
            })
            .fold(0.0, f64::max)
        };
        if !(spread <= t.focal_ambiguity) {
            reasons.push(format!(
                "candidates whose focal lengths differ by {} explain the matches equally well (the focal lengths are not determined by these views)",
                percent(spread)
            ));
        }
        Verdict::from_reasons(reasons)
    }
}
