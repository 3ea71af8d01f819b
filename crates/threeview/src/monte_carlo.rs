//! The paper's Monte Carlo experiment (Sec. 10): noisy images of a scene (each image point
//! perturbed once), F of each pair by the optimal estimator, then the three-view methods (the
//! defaults and the paper's method exactly) and the two-view baseline, with the errors of
//! Eq. (29) and the paper's conventions for failures (f = 0, 90 degrees).

use crate::focal::FocalOptions;
use crate::fundamental::{optimal_fundamental, OptimalOptions};
use crate::motion::{MotionOptions, SignRule};
use crate::geometry::{angle_between, rotation_angle};
use crate::simulate::Scene;
use crate::three_view::{decompose, two_view, FocalMode, ImageGeometry, Options};
use crate::views::{Camera, PairMatches, PAIRS};
use nalgebra::{Matrix3, Vector3};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rayon::prelude::*;

/// The methods compared, in output order. "3view-paper" is the paper's method exactly: free
/// focal lengths from the single start f = f0, the sign rules of Sec. 6 and the plain
/// alternation of Sec. 7; the other three-view methods use the defaults (multi-start focal
/// minimiser, cheirality sign rule, accelerated alternation).
pub const METHODS: [&str; 7] = ["3view", "3view-paper", "3view-eq7", "3view-eq8", "2view01", "2view02", "2view12"];

/// Errors of one method in one trial. Entries that a method does not estimate are NaN.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MethodErrors {
    /// `f_true - f_est` per camera (f_est = 0 on failure).
    pub focal: [f64; 3],
    /// Angle (degrees) between estimated and true translation of each pair (01, 02, 12):
    /// camera j's centre in camera i's frame. 90 on failure.
    pub translation: [f64; 3],
    /// Angle (degrees) of `R_est R_true^T` for each pair's relative rotation. 90 on failure.
    pub rotation: [f64; 3],
    pub failed: bool,
}

pub use crate::views::PairPixels;

/// One trial: the errors of every method, the fundamental matrices, and (optionally) the noisy
/// matches they came from.
#[derive(Debug, Clone)]
pub struct Trial {
    pub methods: [MethodErrors; METHODS.len()],
    /// F of each pair (`x_j^T F x_i = 0`), or None when the estimator failed.
    pub fundamentals: [Option<Matrix3<f64>>; 3],
    pub matches: Option<Vec<PairPixels>>,
}

/// Relative pose of camera j in camera i's frame: (rotation, translation direction).
fn relative(ci: &Camera, cj: &Camera) -> (Matrix3<f64>, Vector3<f64>) {
    let r = cj.rotation * ci.rotation.transpose();
    let centre_j_in_i = ci.rotation * (cj.centre() - ci.centre());
    (r, centre_j_in_i)
}

fn failed(truth: &Scene, cams: &[usize]) -> MethodErrors {
    let mut m = MethodErrors { focal: [f64::NAN; 3], translation: [f64::NAN; 3], rotation: [f64::NAN; 3], failed: true };
    for &c in cams {
        m.focal[c] = truth.cameras[c].focal_length;
    }
    for (k, &(i, j)) in PAIRS.iter().enumerate() {
        if cams.contains(&i) && cams.contains(&j) {
            m.translation[k] = 90.0;
            m.rotation[k] = 90.0;
        }
    }
    m
}

fn errors_of(truth: &Scene, est: &[Camera; 3], cams: &[usize]) -> MethodErrors {
    let mut m = MethodErrors { focal: [f64::NAN; 3], translation: [f64::NAN; 3], rotation: [f64::NAN; 3], failed: false };
    for &c in cams {
        m.focal[c] = truth.cameras[c].focal_length - est[c].focal_length;
    }
    for (k, &(i, j)) in PAIRS.iter().enumerate() {
        if cams.contains(&i) && cams.contains(&j) {
            let (rt, tt) = relative(&truth.cameras[i], &truth.cameras[j]);
            let (re, te) = relative(&est[i], &est[j]);
            m.translation[k] = angle_between(&te, &tt).to_degrees();
            m.rotation[k] = rotation_angle(&(re * rt.transpose())).to_degrees();
        }
    }
    m
}

/// The options of the paper's method exactly (see [`METHODS`]).
pub fn paper_options() -> Options {
    Options {
        focal_mode: FocalMode::Free,
        focal: FocalOptions { multi_start: false, ..FocalOptions::default() },
        motion: MotionOptions { sign_rule: SignRule::Paper, accelerate: false, ..MotionOptions::default() },
        ..Options::default()
    }
}

/// Runs one trial with noise `sigma` (pixels) and seed `seed`.
pub fn trial(scene: &Scene, sigma: f64, f0: f64, seed: u64, keep_matches: bool) -> Trial {
    let mut rng = StdRng::seed_from_u64(seed);
    let observed = scene.observe(sigma, &mut rng);
    let m: Vec<PairPixels> = PAIRS.iter().map(|&(i, j)| (observed[i].clone(), observed[j].clone())).collect();
    let fundamentals = [0, 1, 2].map(|k| optimal_fundamental(&m[k].0, &m[k].1, &OptimalOptions::default()).ok().map(|r| r.f));
    let (w, h) = scene.image_size;
    let mut geometry = ImageGeometry::from_sizes([(w, h); 3]).unwrap_or(ImageGeometry {
        principal_points: [nalgebra::Vector2::new((w - 1.0) / 2.0, (h - 1.0) / 2.0); 3],
        f0,
    });
    geometry.f0 = f0;
    let pm = |k: usize| PairMatches { points_i: &m[k].0, points_j: &m[k].1 };
    let all = [0, 1, 2];
    let three = |opts: Options| -> MethodErrors {
        let [Some(a), Some(b), Some(c)] = fundamentals else { return failed(scene, &all) };
        match decompose([&a, &b, &c], [pm(0), pm(1), pm(2)], &geometry, &opts) {
            Ok(res) => errors_of(scene, &res.cameras, &all),
            Err(_) => failed(scene, &all),
        }
    };
    let two = |k: usize| -> MethodErrors {
        let (i, j) = PAIRS[k];
        let Some(f) = fundamentals[k] else { return failed(scene, &[i, j]) };
        let pp = [geometry.principal_points[i], geometry.principal_points[j]];
        match two_view(&f, pm(k), pp, f0, (i, j)) {
            Ok(tv) => {
                // The pair as cameras, i at the origin (errors_of compares relative poses only).
                let mut est = scene.cameras;
                est[i] = Camera { focal_length: tv.focal_lengths[0], rotation: Matrix3::identity(), translation: Vector3::zeros(), ..est[i] };
                est[j] = Camera { focal_length: tv.focal_lengths[1], rotation: tv.rotation, translation: tv.translation, ..est[j] };
                errors_of(scene, &est, &[i, j])
            }
            Err(_) => failed(scene, &[i, j]),
        }
    };
    let mode = |focal_mode: FocalMode| Options { focal_mode, ..Options::default() };
    let methods = [
        three(mode(FocalMode::Free)),
        three(paper_options()),
        three(mode(FocalMode::EqualMinimise)),
        three(mode(FocalMode::EqualProject)),
        two(0),
        two(1),
        two(2),
    ];
    Trial { methods, fundamentals, matches: keep_matches.then_some(m) }
}

/// `trials` trials with noise `sigma`, seeds `seed, seed + 1, ...`, on all cores when
/// `parallel`; the matches are kept for the first `keep` trials (for peers run elsewhere).
pub fn run(scene: &Scene, sigma: f64, f0: f64, trials: usize, seed: u64, keep: usize, parallel: bool) -> Vec<Trial> {
    let one = |t: usize| trial(scene, sigma, f0, seed.wrapping_add(t as u64), t < keep);
    if parallel {
        (0..trials).into_par_iter().map(one).collect()
    } else {
        (0..trials).map(one).collect()
    }
}
