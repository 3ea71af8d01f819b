//! Joint refinement of the three cameras on the pairwise matches (`refine::refine_on_matches`).


use nalgebra::Vector3;
use rand::Rng;
use threeview::refine::{refine_on_matches, EpipolarOptions, FocalFit};
use threeview::geometry::rotation_exp;
use threeview::ransac::{find_fundamental, RansacOptions};
use threeview::simulate::{random_scene, RandomSceneParams, Scene};
use threeview::{Camera, Error, PairMatches, PAIRS};

/// The scene's cameras in threeview's gauge (camera 0 = world, |C1 - C0| = 1).
fn gauge(cameras: &[Camera; 3]) -> [Camera; 3] {
    let (r0, c0) = (cameras[0].rotation, cameras[0].centre());
    let s = (cameras[1].centre() - c0).norm();
    cameras.map(|c| {
        let rotation = c.rotation * r0.transpose();
        Camera { rotation, translation: -(rotation * (r0 * (c.centre() - c0) / s)), ..c }
    })
}

/// The true cameras with every focal length, rotation and centre disturbed.
fn disturbed(truth: &[Camera; 3], rng: &mut impl Rng, focal: f64, angle: f64, shift: f64) -> [Camera; 3] {
    let mut out = *truth;
    for (k, c) in out.iter_mut().enumerate() {
        c.focal_length *= 1.0 + rng.random_range(-focal..focal);
        if k > 0 {
            let turn = Vector3::from_fn(|_, _| rng.random_range(-angle..angle));
            let centre = c.centre() + Vector3::from_fn(|_, _| rng.random_range(-shift..shift));
            c.rotation = rotation_exp(&turn) * c.rotation;
            c.translation = -(c.rotation * centre);
        }
    }
    out
}

type Pts = (Vec<[f64; 2]>, Vec<[f64; 2]>);

fn matches(scene: &Scene, sigma: f64, rng: &mut impl Rng) -> [Pts; 3] {
    PAIRS.map(|(i, j)| scene.matches(i, j, sigma, rng))
}

fn views(m: &[Pts; 3]) -> [PairMatches<'_>; 3] {
    [0, 1, 2].map(|k| PairMatches { points_i: &m[k].0, points_j: &m[k].1 })
}

fn errors(got: &[Camera; 3], truth: &[Camera; 3]) -> (f64, f64, f64) {
    let mut out = (0.0f64, 0.0f64, 0.0f64);
    for (g, t) in got.iter().zip(truth) {
        out.0 = out.0.max((g.focal_length / t.focal_length - 1.0).abs());
        out.1 = out.1.max(crate::common::rot_err(&g.rotation, &t.rotation));
        out.2 = out.2.max((g.centre() - t.centre()).norm());
    }
    out
}

#[test]
fn exact_matches_give_the_true_cameras_from_a_disturbed_start() {
    let mut rng = crate::common::rng(71);
    for trial in 0..30 {
        let scene = random_scene(&mut rng, &RandomSceneParams::default());
        let truth = gauge(&scene.cameras);
        let m = matches(&scene, 0.0, &mut rng);
        let start = gauge(&disturbed(&truth, &mut rng, 0.1, 0.02, 0.05));
        let all = [0, 1, 2].map(|k| vec![true; m[k].0.len()]);
        let fit = refine_on_matches(&start, &views(&m), Some(&all), &[], &EpipolarOptions::default()).expect("solvable");
        let (fe, re, ce) = errors(&fit.cameras, &truth);
        assert!(fe < 1e-9 && re < 1e-9 && ce < 1e-9, "trial {trial}: focal {fe:e} rotation {re:e} centre {ce:e} ({fit:?})");
        assert!(fit.rms_px < 1e-9 && fit.converged);
        assert!(fit.inliers.iter().all(|f| f.iter().all(|&x| x)), "exact matches are all inliers");
    }
}

#[test]
fn noisy_matches_with_outliers_are_refined_towards_the_truth_and_the_outliers_rejected() {
    let mut rng = crate::common::rng(72);
    let (mut start_err, mut fit_err, mut outliers_kept, mut outliers) = (vec![], vec![], 0, 0);
    for _ in 0..20 {
        let scene = random_scene(&mut rng, &RandomSceneParams { n_points: 200, ..RandomSceneParams::default() });
        let truth = gauge(&scene.cameras);
        let mut m = matches(&scene, 0.5, &mut rng);
        // 20 % gross outliers: the points of image j rotated among the first fifth of the matches.
        let mut bad = [vec![], vec![], vec![]];
        for k in 0..3 {
            let n = m[k].0.len();
            m[k].1[..n / 5].rotate_left(n / 10);
            bad[k] = (0..n).map(|a| a < n / 5).collect::<Vec<_>>();
        }
        let start = gauge(&disturbed(&truth, &mut rng, 0.05, 0.01, 0.03));
        // The first fit sees the inliers of each pair's own robust F (as the pipeline does).
        let first = [0, 1, 2].map(|k| {
            let opts = RansacOptions { threshold: 2.0, ..RansacOptions::default() };
            find_fundamental(&m[k].0, &m[k].1, &opts).expect("RANSAC").inliers
        });
        let fit = refine_on_matches(&start, &views(&m), Some(&first), &[], &EpipolarOptions { inlier_px: 2.0, ..EpipolarOptions::default() })
            .expect("solvable");
        start_err.push(errors(&start, &truth).0);
        fit_err.push(errors(&fit.cameras, &truth).0);
        for (bad, kept) in bad.iter().zip(&fit.inliers) {
            outliers += bad.iter().filter(|&&b| b).count();
            outliers_kept += bad.iter().zip(kept).filter(|(&b, &i)| b && i).count();
        }
        assert!(fit.rms_px < 0.6, "Sampson RMS {} with 0.5 px noise", fit.rms_px);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (s, f) = (median(&mut start_err), median(&mut fit_err));
    assert!(f < 0.5 * s, "median focal error {f} from a start of {s}");
    // A shuffled match can land on its epipolar line by chance; almost none do.
    assert!((outliers_kept as f64) < 0.03 * outliers as f64, "{outliers_kept} of {outliers} outliers kept");
}

#[test]
fn noisy_matches_lead_from_a_disturbed_start_to_the_minimum_reached_from_the_truth() {
    let mut rng = crate::common::rng(75);
    for trial in 0..20 {
        let scene = random_scene(&mut rng, &RandomSceneParams { n_points: 200, ..RandomSceneParams::default() });
        let truth = gauge(&scene.cameras);
        let m = matches(&scene, 0.5, &mut rng);
        let all = [0, 1, 2].map(|k| vec![true; m[k].0.len()]);
        // No reselection: both fits see the same matches.
        let opts = EpipolarOptions { reselections: 0, max_iterations: 200, ..EpipolarOptions::default() };
        let start = gauge(&disturbed(&truth, &mut rng, 0.05, 0.01, 0.03));
        let fit = refine_on_matches(&start, &views(&m), Some(&all), &[], &opts).expect("solvable");
        let from_truth = refine_on_matches(&truth, &views(&m), Some(&all), &[], &opts).expect("solvable");
        // The same minimum, to within what the fits' stopping rule leaves: a small fraction of
        // the focal lengths' standard deviations (about 2 % at most here), rotations and
        // centres within 1e-3 (radians, baselines).
        let (fe, re, ce) = errors(&fit.cameras, &from_truth.cameras);
        let sd = fit.focal_std.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(fe < 0.1 * sd && re < 1e-3 && ce < 1e-3, "trial {trial}: {fe:e} (sd {sd:e}) {re:e} {ce:e}\n{fit:?}\n{from_truth:?}");
        assert!(fit.converged && from_truth.converged);
        // One minimum, one cost (to the stopping rule's tolerance): what multi-start selection compares.
        let tolerance = threeview::refine::FUNCTION_TOLERANCE;
        assert!(fit.cost > 0.0 && (fit.cost - from_truth.cost).abs() < tolerance * fit.cost, "{} against {}", fit.cost, from_truth.cost);
    }
}

#[test]
fn held_and_shared_focal_lengths() {
    let mut rng = crate::common::rng(73);
    let scene = random_scene(&mut rng, &RandomSceneParams { focal_range: (1.0, 1.0), ..RandomSceneParams::default() });
    let truth = gauge(&scene.cameras);
    let m = matches(&scene, 0.0, &mut rng);
    let start = gauge(&disturbed(&truth, &mut rng, 0.1, 0.02, 0.05));
    let held = refine_on_matches(&start, &views(&m), None, &[], &EpipolarOptions { focal: FocalFit::Held, inlier_px: 50.0, ..Default::default() }).unwrap();
    for (h, s) in held.cameras.iter().zip(&start) {
        assert_eq!(h.focal_length, s.focal_length);
    }
    // Exact matches: the free fit's cost is zero to rounding, the wrong held focal lengths' is not.
    let free = refine_on_matches(&start, &views(&m), None, &[], &EpipolarOptions { inlier_px: 50.0, ..Default::default() }).unwrap();
    assert!(free.cost < 1e-12 && held.cost > 1e3 * free.cost.max(1e-15), "free {:e}, held {:e}", free.cost, held.cost);
    let shared = refine_on_matches(&start, &views(&m), None, &[], &EpipolarOptions { focal: FocalFit::Shared, inlier_px: 50.0, ..Default::default() }).unwrap();
    let (fe, re, ce) = errors(&shared.cameras, &truth);
    assert!(fe < 1e-9 && re < 1e-9 && ce < 1e-9, "shared: {fe:e} {re:e} {ce:e}");
    assert!(shared.cameras.iter().all(|c| c.focal_length == shared.cameras[0].focal_length));
}

#[test]
fn bad_arguments_are_typed_errors() {
    let mut rng = crate::common::rng(74);
    let scene = random_scene(&mut rng, &RandomSceneParams::default());
    let truth = gauge(&scene.cameras);
    let m = matches(&scene, 0.0, &mut rng);
    let opts = EpipolarOptions::default();
    let mut bad = truth;
    bad[1].focal_length = -1.0;
    assert!(matches!(refine_on_matches(&bad, &views(&m), None, &[], &opts), Err(Error::InvalidInput { .. })));
    let mut bad = truth;
    bad[2].rotation *= 1.01;
    assert!(matches!(refine_on_matches(&bad, &views(&m), None, &[], &opts), Err(Error::InvalidInput { .. })));
    let mut bad = truth;
    bad[1].translation = bad[0].translation;
    assert!(matches!(refine_on_matches(&bad, &views(&m), None, &[], &opts), Err(Error::DegenerateConfiguration { .. })));
    for o in [EpipolarOptions { inlier_px: 0.0, ..opts }, EpipolarOptions { loss_scale_px: f64::NAN, ..opts }, EpipolarOptions { loss_scale_px: 1e-200, ..opts }, EpipolarOptions { max_iterations: 0, ..opts }] {
        assert!(matches!(refine_on_matches(&truth, &views(&m), None, &[], &o), Err(Error::InvalidInput { .. })));
    }
    let short = [vec![true; 3], vec![true; m[1].0.len()], vec![true; m[2].0.len()]];
    assert!(matches!(refine_on_matches(&truth, &views(&m), Some(&short), &[], &opts), Err(Error::InvalidInput { .. })));
    let few = [0, 1, 2].map(|k| (0..m[k].0.len()).map(|a| k != 2 || a < 5).collect::<Vec<_>>());
    assert!(matches!(refine_on_matches(&truth, &views(&m), Some(&few), &[], &opts), Err(Error::TooFewMatches { pair: (1, 2), got: 5, .. })));
    let mut nan = m.clone();
    nan[0].0[3][0] = f64::NAN;
    assert!(matches!(refine_on_matches(&truth, &views(&nan), None, &[], &opts), Err(Error::InvalidInput { .. })));
}

#[test]
fn the_focal_standard_deviation_predicts_the_spread_over_noise_draws() {
    let mut rng = crate::common::rng(76);
    let scene = random_scene(&mut rng, &RandomSceneParams { n_points: 150, ..RandomSceneParams::default() });
    let truth = gauge(&scene.cameras);
    let opts = EpipolarOptions { reselections: 0, ..EpipolarOptions::default() };
    let (mut logs, mut predicted) = (vec![[0.0; 3]; 0], vec![]);
    for _ in 0..200 {
        let m = matches(&scene, 1.0, &mut rng);
        let all = [0, 1, 2].map(|k| vec![true; m[k].0.len()]);
        let fit = refine_on_matches(&truth, &views(&m), Some(&all), &[], &opts).expect("solvable");
        logs.push(fit.cameras.map(|c| c.focal_length.ln()));
        predicted.push(fit.focal_std);
    }
    for k in 0..3 {
        let mean = logs.iter().map(|l| l[k]).sum::<f64>() / logs.len() as f64;
        let spread = (logs.iter().map(|l| (l[k] - mean).powi(2)).sum::<f64>() / (logs.len() - 1) as f64).sqrt();
        let said = predicted.iter().map(|p| p[k]).sum::<f64>() / predicted.len() as f64;
        assert!((said / spread - 1.0).abs() < 0.25, "camera {k}: predicted {said:.4} against an observed spread of {spread:.4}");
    }
}

fn tracks_of(scene: &Scene, sigma: f64, rng: &mut impl Rng) -> Vec<[[f64; 2]; 3]> {
    use rand_distr::{Distribution, Normal};
    let noise = Normal::new(0.0, sigma.max(1e-300)).unwrap();
    scene
        .points
        .iter()
        .map(|x| {
            [0, 1, 2].map(|v| {
                let p = scene.project(v, x);
                if sigma > 0.0 { [p[0] + noise.sample(rng), p[1] + noise.sample(rng)] } else { p }
            })
        })
        .collect()
}

#[test]
fn exact_tracks_keep_the_true_cameras_the_minimum() {
    let mut rng = crate::common::rng(77);
    for trial in 0..20 {
        let scene = random_scene(&mut rng, &RandomSceneParams::default());
        let truth = gauge(&scene.cameras);
        let m = matches(&scene, 0.0, &mut rng);
        let tracks = tracks_of(&scene, 0.0, &mut rng);
        let start = gauge(&disturbed(&truth, &mut rng, 0.1, 0.02, 0.05));
        let all = [0, 1, 2].map(|k| vec![true; m[k].0.len()]);
        let fit = refine_on_matches(&start, &views(&m), Some(&all), &tracks, &EpipolarOptions::default()).expect("solvable");
        let (fe, re, ce) = errors(&fit.cameras, &truth);
        assert!(fe < 1e-8 && re < 1e-8 && ce < 1e-8, "trial {trial}: focal {fe:e} rotation {re:e} centre {ce:e}");
    }
}

#[test]
fn tracks_determine_nearly_collinear_centres_better_than_pairwise_matches() {
    use threeview::simulate::camera_looking_at;
    let mut rng = crate::common::rng(78);
    let pp = nalgebra::Vector2::new(511.5, 383.5);
    let (mut pairwise, mut with_tracks) = (vec![], vec![]);
    for _ in 0..20 {
        // Centres on a line but for a 0.05 offset of the middle one (smallest angle ~3 deg),
        // all looking at the point cloud: a camera moving along a facade.
        let centres = [Vector3::new(-1.0, 0.0, -4.0), Vector3::new(0.0, 0.05, -4.0), Vector3::new(1.0, 0.0, -4.0)];
        let cameras = [0, 1, 2].map(|k| {
            let target = Vector3::from_fn(|_, _| rng.random_range(-0.2..0.2));
            camera_looking_at(rng.random_range(900.0..1300.0), pp, centres[k], target, rng.random_range(-0.1..0.1))
        });
        let points = (0..150).map(|_| Vector3::from_fn(|_, _| rng.random_range(-0.8..0.8))).collect();
        let scene = Scene { cameras, image_size: (1024.0, 768.0), points };
        let truth = gauge(&scene.cameras);
        let m = matches(&scene, 0.5, &mut rng);
        let tracks = tracks_of(&scene, 0.5, &mut rng);
        let all = [0, 1, 2].map(|k| vec![true; m[k].0.len()]);
        let opts = EpipolarOptions { reselections: 0, max_iterations: 200, ..EpipolarOptions::default() };
        let without = refine_on_matches(&truth, &views(&m), Some(&all), &[], &opts).expect("solvable");
        let with = refine_on_matches(&truth, &views(&m), Some(&all), &tracks, &opts).expect("solvable");
        pairwise.push(errors(&without.cameras, &truth).2);
        with_tracks.push(errors(&with.cameras, &truth).2);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (a, b) = (median(&mut pairwise), median(&mut with_tracks));
    assert!(b < 0.5 * a, "median centre error {b} with tracks against {a} from the pairwise matches alone");
}

#[test]
fn a_weak_focal_prior_barely_moves_determined_focal_lengths_and_holds_undetermined_ones() {
    use threeview::refine::FocalPrior;
    let mut rng = crate::common::rng(91);
    let scene = random_scene(&mut rng, &RandomSceneParams { n_points: 1000, ..RandomSceneParams::default() });
    let truth = gauge(&scene.cameras);
    let m = matches(&scene, 0.3, &mut rng);
    let all = [0, 1, 2].map(|k| vec![true; m[k].0.len()]);
    let opts = EpipolarOptions { reselections: 0, max_iterations: 200, ..EpipolarOptions::default() };
    let free = refine_on_matches(&truth, &views(&m), Some(&all), &[], &opts).unwrap();
    // A prior 30 % off: with log_sigma 0.3 the focal lengths move towards it by about their own
    // standard deviation at 0.3 px noise (the cost counts residuals as if the noise were 1 px,
    // and the three move together), and 100x less with log_sigma 3 (to first order the shift
    // scales with the prior's information, 1 / log_sigma^2).
    let prior = FocalPrior { focal: truth.map(|c| 1.3 * c.focal_length), log_sigma: 0.3 };
    let with = refine_on_matches(&truth, &views(&m), Some(&all), &[], &EpipolarOptions { focal_prior: Some(prior), ..opts }).unwrap();
    let weak = FocalPrior { log_sigma: 3.0, ..prior };
    let weaker = refine_on_matches(&truth, &views(&m), Some(&all), &[], &EpipolarOptions { focal_prior: Some(weak), ..opts }).unwrap();
    for k in 0..3 {
        let shift = (with.cameras[k].focal_length / free.cameras[k].focal_length).ln();
        let weak_shift = (weaker.cameras[k].focal_length / free.cameras[k].focal_length).ln();
        assert!(shift > 0.0 && shift < 2.0 * free.focal_std[k], "camera {k}: shift {shift:e}, std {:e}", free.focal_std[k]);
        assert!(weak_shift > 0.0 && (weak_shift / shift - 0.01).abs() < 0.002, "camera {k}: {weak_shift:e} against {shift:e}");
    }
    // The prior's term is part of the cost.
    assert!(with.cost > free.cost);
    // A tight prior pins the focal lengths to it.
    let tight = FocalPrior { log_sigma: 1e-6, ..prior };
    let pinned = refine_on_matches(&truth, &views(&m), Some(&all), &[], &EpipolarOptions { focal_prior: Some(tight), ..opts }).unwrap();
    for (c, p) in pinned.cameras.iter().zip(prior.focal) {
        assert!((c.focal_length / p - 1.0).abs() < 1e-3, "{} against the prior {p}", c.focal_length);
    }
    for bad in [FocalPrior { focal: [0.0, 1.0, 1.0], log_sigma: 0.3 }, FocalPrior { log_sigma: f64::NAN, ..prior }] {
        let o = EpipolarOptions { focal_prior: Some(bad), ..opts };
        assert!(matches!(refine_on_matches(&truth, &views(&m), Some(&all), &[], &o), Err(Error::InvalidInput { .. })));
    }
}

#[test]
fn the_fit_does_not_depend_on_the_number_of_threads() {
    // Enough matches and tracks that the track terms and the pairs' sums run on separate
    // threads, so that the order they are added in matters.
    let mut rng = crate::common::rng(79);
    let scene = random_scene(&mut rng, &RandomSceneParams { n_points: 2500, ..RandomSceneParams::default() });
    let truth = gauge(&scene.cameras);
    let m = matches(&scene, 0.5, &mut rng);
    let tracks = tracks_of(&scene, 0.5, &mut rng);
    let start = gauge(&disturbed(&truth, &mut rng, 0.1, 0.02, 0.05));
    let all = [0, 1, 2].map(|k| vec![true; m[k].0.len()]);
    let fit_with = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool");
        pool.install(|| refine_on_matches(&start, &views(&m), Some(&all), &tracks, &EpipolarOptions::default())).expect("solvable")
    };
    let one = fit_with(1);
    assert!(one.iterations > 1, "the test needs a fit that iterates");
    for threads in [2, 3] {
        assert_eq!(fit_with(threads), one, "{threads} threads");
    }
}
