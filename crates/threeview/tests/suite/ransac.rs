//! Robust F: outliers, planes, seeds, the real-focal check.

use crate::common::*;
use nalgebra::Matrix3;
use rand::Rng;
use threeview::fundamental::{optimal_fundamental, OptimalOptions};
use threeview::ransac::{find_fundamental, RansacOptions};
use threeview::PairPixels;

fn dist(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let (a, b) = (a / a.norm(), b / b.norm());
    (a - b).norm().min((a + b).norm())
}

/// Matches of pair (0, 1) with noise and a fraction of outliers (uniform in the image);
/// returns the points, the truth mask and the true F.
fn with_outliers(seed: u64, n: usize, sigma: f64, outliers: f64) -> (PairPixels, Vec<bool>, Matrix3<f64>) {
    let p = threeview::simulate::RandomSceneParams { n_points: n, ..Default::default() };
    let mut r = rng(seed);
    let scene = threeview::simulate::random_scene(&mut r, &p);
    let (mut a, mut b) = scene.matches(0, 1, sigma, &mut r);
    let mut truth = vec![true; n];
    for k in 0..n {
        if r.random::<f64>() < outliers {
            b[k] = [r.random_range(0.0..1024.0), r.random_range(0.0..768.0)];
            a[k] = [a[k][0], a[k][1]];
            truth[k] = false;
        }
    }
    ((a, b), truth, scene.fundamental(0, 1))
}

#[test]
fn outliers_do_not_degrade_the_estimate() {
    // Threshold 3 sigma: 99.7 % of the true matches lie within it.
    let opts = RansacOptions { threshold: 1.5, ..RansacOptions::default() };
    for outliers in [0.0, 0.3, 0.6] {
        let (mut err, mut recall, mut precision, mut ratio) = (vec![], vec![], vec![], vec![]);
        for seed in 0..30 {
            let ((a, b), truth, f_true) = with_outliers(seed, 300, 0.5, outliers);
            let res = find_fundamental(&a, &b, &opts).unwrap();
            let tp = res.inliers.iter().zip(&truth).filter(|(x, y)| **x && **y).count() as f64;
            recall.push(tp / truth.iter().filter(|&&t| t).count() as f64);
            precision.push(tp / res.num_inliers as f64);
            err.push(dist(&res.f, &f_true));
            // Oracle: the ML estimate from the true inliers alone.
            let (ia, ib): (Vec<_>, Vec<_>) = a.iter().zip(&b).zip(&truth).filter(|(_, &t)| t).map(|((p, q), _)| (*p, *q)).unzip();
            let oracle = optimal_fundamental(&ia, &ib, &OptimalOptions::default()).unwrap();
            ratio.push(dist(&res.f, &f_true) / dist(&oracle.f, &f_true));
        }
        let med = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (e, rc, pr, q) = (med(err), med(recall), med(precision), med(ratio));
        println!(
            "outliers {:.0} %: median |F - F_true| {e:.2e} ({q:.3} x the oracle on the true inliers), inlier recall {rc:.3}, precision {pr:.3}",
            outliers * 100.0
        );
        // At 60 % a few uniform outliers fall within the threshold of the epipolar lines.
        assert!(q < 1.15, "robust F is {q} x worse than the oracle");
        assert!(rc > 0.98 && pr > 0.97, "recall {rc} precision {pr}");
        assert!(e < 2e-3, "F error {e}");
    }
}

#[test]
fn exact_inliers_give_the_exact_f_and_the_seed_reproduces() {
    let ((a, b), truth, f_true) = with_outliers(7, 200, 0.0, 0.4);
    let opts = RansacOptions { seed: 5, ..RansacOptions::default() };
    let r1 = find_fundamental(&a, &b, &opts).unwrap();
    let r2 = find_fundamental(&a, &b, &opts).unwrap();
    assert_eq!(r1, r2, "same seed, same result");
    assert_eq!(r1.inliers, truth);
    assert!(dist(&r1.f, &f_true) < 1e-10, "{}", dist(&r1.f, &f_true));
}

#[test]
fn a_planar_scene_is_reported_not_solved_silently() {
    // All points on one plane: every sample is plane-degenerate.
    let mut r = rng(8);
    let scene = default_scene(8);
    let pts: Vec<nalgebra::Vector3<f64>> =
        (0..100).map(|_| nalgebra::Vector3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), 0.0)).collect();
    let a: Vec<[f64; 2]> = pts.iter().map(|x| scene.project(0, x)).collect();
    let b: Vec<[f64; 2]> = pts.iter().map(|x| scene.project(1, x)).collect();
    let res = find_fundamental(&a, &b, &RansacOptions { max_iterations: 500, ..RansacOptions::default() });
    match res {
        Err(threeview::Error::DegenerateConfiguration { .. }) => {}
        Ok(r) => assert!(r.degenerate_samples > 0, "planar samples must be flagged: {r:?}"),
        Err(e) => panic!("unexpected {e}"),
    }
}

#[test]
fn bad_input_is_rejected() {
    let ((a, b), _, _) = with_outliers(9, 50, 0.5, 0.0);
    assert!(matches!(find_fundamental(&a[..5], &b[..5], &RansacOptions::default()), Err(threeview::Error::TooFewMatches { .. })));
    assert!(matches!(find_fundamental(&a, &b[..40], &RansacOptions::default()), Err(threeview::Error::InvalidInput { .. })));
    let bad = RansacOptions { threshold: -1.0, ..RansacOptions::default() };
    assert!(matches!(find_fundamental(&a, &b, &bad), Err(threeview::Error::InvalidInput { .. })));
}
