//! Property-based tests (proptest, fixed seed, bounded cases): over random camera
//! configurations, noise levels and corruptions, every public entry point returns a typed
//! error or a finite result, never panics, and every loop ends.

use crate::common::*;
use nalgebra::{Vector2, Vector3};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use threeview::points::{correct_and_triangulate, Observation, PointOptions};
use threeview::ransac::{find_fundamental, RansacOptions};
use threeview::simulate::{random_scene, RandomSceneParams};
use threeview::{two_view, Error, FocalMode, ImageGeometry, Options, SignRule, ThreeViewCameras, PAIRS};

/// Cases per property; the whole file runs in well under a second in release mode.
const CASES: u32 = 256;

fn config() -> Config {
    Config { cases: CASES, rng_seed: RngSeed::Fixed(20140601), failure_persistence: None, ..Config::default() }
}

/// Values that break naive code: NaN, infinities, zero, huge and tiny magnitudes.
fn nasty() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        Just(1e300),
        Just(-1e-300),
        -1e4..1e4f64,
    ]
}

/// One corruption of the data of a solvable scene.
#[derive(Debug, Clone)]
enum Corruption {
    None,
    /// Replace one entry of F_k.
    FEntry { k: usize, entry: usize, value: f64 },
    /// Replace one match of pair k.
    Point { k: usize, index: usize, value: f64 },
    /// Keep only the first `keep` matches of pair k.
    Truncate { k: usize, keep: usize },
    /// Swap two fundamental matrices (an inconsistent triple).
    Swap { a: usize, b: usize },
    /// Replace a fraction of all matches by uniform outliers.
    Outliers { fraction: f64 },
}

fn corruption() -> impl Strategy<Value = Corruption> {
    prop_oneof![
        Just(Corruption::None),
        (0..3usize, 0..9usize, nasty()).prop_map(|(k, entry, value)| Corruption::FEntry { k, entry, value }),
        (0..3usize, 0..200usize, nasty()).prop_map(|(k, index, value)| Corruption::Point { k, index, value }),
        (0..3usize, 0..8usize).prop_map(|(k, keep)| Corruption::Truncate { k, keep }),
        (0..3usize, 0..3usize).prop_map(|(a, b)| Corruption::Swap { a, b }),
        (0.0..0.6f64).prop_map(|fraction| Corruption::Outliers { fraction }),
    ]
}

fn assert_finite(res: &ThreeViewCameras) {
    for c in &res.cameras {
        assert!(c.focal_length.is_finite() && c.focal_length > 0.0, "focal length {}", c.focal_length);
        assert!(c.rotation.iter().chain(c.translation.iter()).all(|v| v.is_finite()), "pose {c:?}");
    }
    let d = &res.diagnostics;
    assert!(d.min_centre_angle_deg.is_finite() && d.focal.cost.is_finite() && d.f0.is_finite());
    assert!(d.focal.iterations <= Options::default().focal.max_iterations, "focal iterations unbounded");
    assert!(d.motion.iterations <= Options::default().motion.max_iterations);
    for p in &d.pairs {
        assert!([p.axis_coplanarity, p.isosceles_asymmetry, p.rotation_deg, p.epipolar_rms_px].iter().all(|v| v.is_finite()));
        assert!(p.homography_rms_px.is_none_or(f64::is_finite));
    }
    assert_eq!(res.reliable, res.warnings.is_empty());
}

proptest! {
    #![proptest_config(config())]

    /// Random scenes (optionally fixating), noise, F by 8-point or exact, one corruption, any
    /// focal mode and sign rule.
    #[test]
    fn decompose_is_total(
        seed in any::<u64>(),
        fixate in any::<[bool; 3]>(),
        spread in 0.05..1.2f64,
        n_points in 5..80usize,
        sigma in prop_oneof![Just(0.0), 0.0..3.0f64],
        fit_f in any::<bool>(),
        c in corruption(),
        mode in 0..3usize,
        paper_rule in any::<bool>(),
    ) {
        let mut r = rng(seed);
        let p = RandomSceneParams { fixate, spread, n_points, ..RandomSceneParams::default() };
        let scene = random_scene(&mut r, &p);
        let mut obs = if fit_f && n_points >= 8 { observe_noisy(&scene, sigma, &mut r) } else { observe(&scene, sigma, &mut r) };
        match c {
            Corruption::None => {}
            Corruption::FEntry { k, entry, value } => obs.f[k][entry] = value,
            Corruption::Point { k, index, value } => {
                let n = obs.m[k].0.len();
                obs.m[k].1[index % n][index % 2] = value;
            }
            Corruption::Truncate { k, keep } => {
                obs.m[k].0.truncate(keep);
                obs.m[k].1.truncate(keep);
            }
            Corruption::Swap { a, b } => obs.f.swap(a, b),
            Corruption::Outliers { fraction } => {
                for (a, b) in obs.m.iter_mut() {
                    let n = (a.len() as f64 * fraction) as usize;
                    for k in 0..n {
                        a[k] = [(k * 37 % 1024) as f64, (k * 91 % 768) as f64];
                        b[k] = [(k * 53 % 1024) as f64, (k * 17 % 768) as f64];
                    }
                }
            }
        }
        let mut o = Options { focal_mode: [FocalMode::Free, FocalMode::EqualMinimise, FocalMode::EqualProject][mode], ..Options::default() };
        o.motion.sign_rule = if paper_rule { SignRule::Paper } else { SignRule::Cheirality };
        match run(&scene, &obs, &o) {
            Ok(res) => assert_finite(&res),
            Err(Error::InvalidInput { argument, problem }) => prop_assert!(!argument.is_empty() && !problem.is_empty()),
            Err(_) => {}
        }
    }

    /// Two-view on any pair of a random scene with noise and a random principal-point error.
    #[test]
    fn two_view_is_total(seed in any::<u64>(), sigma in 0.0..3.0f64, k in 0..3usize, pp_err in -200.0..200.0f64, f0 in prop_oneof![Just(-1.0), 1.0..5000.0f64]) {
        let mut r = rng(seed);
        let scene = default_scene(seed);
        let obs = observe_noisy(&scene, sigma, &mut r);
        let g = ImageGeometry::from_sizes([scene.image_size; 3]).unwrap();
        let (i, j) = PAIRS[k];
        let pp = [g.principal_points[i] + Vector2::repeat(pp_err), g.principal_points[j]];
        let m = threeview::PairMatches { points_i: &obs.m[k].0, points_j: &obs.m[k].1 };
        if let Ok(tv) = two_view(&obs.f[k], m, pp, f0, (i, j)) {
            prop_assert!(tv.focal_lengths.iter().all(|f| f.is_finite() && *f > 0.0));
            prop_assert!(tv.rotation.iter().chain(tv.translation.iter()).all(|v| v.is_finite()));
        }
    }

    /// Robust F on matches with outliers and nasty values; bounded iterations.
    #[test]
    fn find_fundamental_is_total(seed in any::<u64>(), sigma in 0.0..3.0f64, outliers in 0.0..0.8f64, bad in proptest::option::of(nasty()), threshold in prop_oneof![Just(0.0), 0.1..10.0f64]) {
        let mut r = rng(seed);
        let scene = default_scene(seed);
        let (mut a, b) = scene.matches(0, 1, sigma, &mut r);
        let n = (a.len() as f64 * outliers) as usize;
        for (k, p) in a.iter_mut().take(n).enumerate() {
            *p = [(k * 131 % 1024) as f64, (k * 71 % 768) as f64];
        }
        if let Some(v) = bad {
            a[0][1] = v;
        }
        let opts = RansacOptions { threshold, max_iterations: 300, seed, ..RansacOptions::default() };
        if let Ok(res) = find_fundamental(&a, &b, &opts) {
            prop_assert!(res.f.iter().all(|v| v.is_finite()) && res.iterations <= 300);
            prop_assert_eq!(res.num_inliers, res.inliers.iter().filter(|&&x| x).count());
        }
    }

    /// Correction and triangulation of noisy, partly missing or nasty observations.
    #[test]
    fn points_are_total(seed in any::<u64>(), obs in proptest::collection::vec((any::<u8>(), nasty(), nasty(), -1e4..1e4f64), 0..30), rot in -4.0..4.0f64) {
        let scene = default_scene(seed);
        let mut cams = scene.cameras;
        cams[2].rotation = threeview::geometry::rotation_exp(&Vector3::new(rot, 0.1, -0.2));
        let o: Vec<Observation> = obs.iter().map(|&(mask, x, y, z)| [0, 1, 2].map(|v| (mask >> v & 1 == 1).then_some([x + z * v as f64, y]))).collect();
        let opts = PointOptions { parallel: false, ..PointOptions::default() };
        match correct_and_triangulate(&cams, &o, &opts) {
            Ok(points) => {
                prop_assert_eq!(points.len(), o.len());
                for p in points.iter().filter(|p| p.converged) {
                    prop_assert!(p.xyz.iter().all(|v| v.is_finite()) && p.error_px.is_finite());
                }
            }
            Err(Error::InvalidInput { argument, .. }) => prop_assert_eq!(argument, "observations"),
            Err(e) => prop_assert!(false, "unexpected {e}"),
        }
    }
}

/// Found by the fuzzer: a finite observation of ~1e180 px overflowed the squared correction
/// and was returned as a converged point with an infinite error; such coordinates are now
/// rejected by name.
#[test]
fn huge_observation_is_rejected() {
    let scene = default_scene(3);
    let o: Observation = [Some([640.052978515625, 2.490478515625]), None, Some([2.7266653207136696e180, 640.052978515625])];
    let opts = PointOptions { parallel: false, ..PointOptions::default() };
    match correct_and_triangulate(&scene.cameras, &[o], &opts) {
        Err(Error::InvalidInput { argument, problem }) => assert!(argument == "observations" && problem.contains("1e8"), "{problem}"),
        other => panic!("expected InvalidInput, got {other:?}"),
    }
}
