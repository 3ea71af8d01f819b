//! Fundamental matrices from matches: 8-point and the optimal (EFNS + ML) estimator.

use crate::common::*;
use nalgebra::Matrix3;
use threeview::correction::correct_two_view;
use threeview::fundamental::{eight_point, optimal_fundamental, sampson_fundamental, OptimalOptions};

/// Aligns sign and returns the Frobenius distance of two unit-norm matrices.
fn dist(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let (a, b) = (a / a.norm(), b / b.norm());
    (a - b).norm().min((a + b).norm())
}

/// RMS reprojection error per image point of F on the matches (exact optimal correction).
fn reprojection_rms(f: &Matrix3<f64>, a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    let s = 1000.0;
    let sc = Matrix3::new(s, 0.0, 0.0, 0.0, s, 0.0, 0.0, 0.0, 1.0);
    let g = sc * f.transpose() * sc; // (x_i, G x_j) = 0 in units of s
    let mut e = 0.0;
    for (p, q) in a.iter().zip(b) {
        let x = nalgebra::Vector3::new(p[0] / s, p[1] / s, 1.0);
        let y = nalgebra::Vector3::new(q[0] / s, q[1] / s, 1.0);
        let c = correct_two_view(&g, &[x, y]);
        e += (c.x[0] - x).norm_squared() + (c.x[1] - y).norm_squared();
    }
    (e / (2 * a.len()) as f64).sqrt() * s
}

#[test]
fn exact_matches_give_the_exact_fundamental_matrix() {
    let mut r = rng(51);
    for seed in 0..100 {
        let scene = default_scene(seed);
        let (a, b) = scene.matches(0, 1, 0.0, &mut r);
        let f = optimal_fundamental(&a, &b, &OptimalOptions::default()).unwrap();
        assert!(dist(&f.f, &scene.fundamental(0, 1)) < 1e-10, "{}", dist(&f.f, &scene.fundamental(0, 1)));
        assert!(f.rms_px < 1e-9 && f.converged);
        assert!(f.f.determinant().abs() < 1e-12);
    }
}

#[test]
fn noisy_matches_the_ml_estimate_beats_the_eight_point() {
    let mut r = rng(52);
    let (mut gain, mut truth_dist_8, mut truth_dist_ml) = (vec![], vec![], vec![]);
    for seed in 0..100 {
        let scene = default_scene(seed);
        let (a, b) = scene.matches(0, 1, 1.0, &mut r);
        let f8 = eight_point(&a, &b).unwrap();
        let ml = optimal_fundamental(&a, &b, &OptimalOptions::default()).unwrap();
        assert!(ml.converged, "seed {seed}: {ml:?}");
        let (e8, eml) = (reprojection_rms(&f8, &a, &b), reprojection_rms(&ml.f, &a, &b));
        assert!((eml - ml.rms_px).abs() < 1e-6 * eml, "reported {} vs recomputed {}", ml.rms_px, eml);
        assert!(eml <= e8 * (1.0 + 1e-9), "ML {eml} worse than 8-point {e8}");
        gain.push(e8 / eml);
        truth_dist_8.push(dist(&f8, &scene.fundamental(0, 1)));
        truth_dist_ml.push(dist(&ml.f, &scene.fundamental(0, 1)));
    }
    gain.sort_by(f64::total_cmp);
    truth_dist_8.sort_by(f64::total_cmp);
    truth_dist_ml.sort_by(f64::total_cmp);
    println!(
        "8-point / ML reprojection error: median {:.4}; distance to the true F: 8-point {:.2e}, ML {:.2e} (medians)",
        gain[50], truth_dist_8[50], truth_dist_ml[50]
    );
    assert!(truth_dist_ml[50] <= truth_dist_8[50]);
}

#[test]
fn the_levenberg_marquardt_fallback_takes_over_when_efns_is_cut_short() {
    let mut r = rng(53);
    for seed in 0..20 {
        let scene = default_scene(seed);
        let (a, b) = scene.matches(0, 1, 0.5, &mut r);
        let full = optimal_fundamental(&a, &b, &OptimalOptions::default()).unwrap();
        assert!(!full.fallback);
        let cut = optimal_fundamental(&a, &b, &OptimalOptions { max_efns_iterations: 1, max_outer_iterations: 1 }).unwrap();
        assert!(cut.fallback && cut.converged);
        assert!(cut.f.determinant().abs() < 1e-12);
        // Sampson minimum vs reprojection minimum: equal to first order.
        assert!(cut.rms_px <= full.rms_px * 1.001, "fallback {} vs EFNS {}", cut.rms_px, full.rms_px);
    }
}

#[test]
fn the_sampson_fit_reaches_the_exact_f_from_a_nearby_start_and_the_ml_one_on_noise() {
    let mut r = rng(54);
    for seed in 0..20 {
        let scene = default_scene(seed);
        let truth = scene.fundamental(0, 1);
        let (a, b) = scene.matches(0, 1, 0.0, &mut r);
        let start = eight_point(&a, &b).unwrap() + Matrix3::from_fn(|i, j| 1e-4 * ((3 * i + j) as f64 - 4.0)) * truth.norm();
        let f = sampson_fundamental(&a, &b, &start, None).unwrap();
        assert!(dist(&f, &truth) < 1e-9, "seed {seed}: {:.2e}", dist(&f, &truth));
        assert!(f.determinant().abs() < 1e-12);
        let (a, b) = scene.matches(0, 1, 1.0, &mut r);
        let ml = optimal_fundamental(&a, &b, &OptimalOptions::default()).unwrap();
        let fit = sampson_fundamental(&a, &b, &eight_point(&a, &b).unwrap(), None).unwrap();
        // The Sampson minimum and the reprojection minimum agree to first order.
        assert!(reprojection_rms(&fit, &a, &b) <= ml.rms_px * 1.001, "seed {seed}");
    }
}

#[test]
fn the_sampson_fit_refuses_few_matches_and_a_bad_start() {
    let scene = default_scene(1);
    let (a, b) = scene.matches(0, 1, 0.0, &mut rng(55));
    assert!(matches!(sampson_fundamental(&a[..7], &b[..7], &scene.fundamental(0, 1), None), Err(threeview::Error::TooFewMatches { .. })));
    assert!(matches!(sampson_fundamental(&a, &b, &Matrix3::zeros(), None), Err(threeview::Error::InvalidInput { .. })));
    assert!(matches!(sampson_fundamental(&a, &b, &Matrix3::from_element(f64::NAN), None), Err(threeview::Error::InvalidInput { .. })));
    let mut bad = a.clone();
    bad[3] = [f64::NAN, 1.0];
    assert!(matches!(sampson_fundamental(&bad, &b, &scene.fundamental(0, 1), None), Err(threeview::Error::InvalidInput { .. })));
}
