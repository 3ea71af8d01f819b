//! The division model estimated from pairs of a distorting lens: exact data recover lambda to
//! the search's tolerance, noisy data within the stated uncertainty, pinhole data give ~0.

use crate::common::rng;
use rand::Rng;
use rand_distr::StandardNormal;
use threeview::distortion::{estimate_division, half_diagonal, Division, DivisionOptions};
use threeview::simulate::{random_scene, RandomSceneParams};
use threeview::{PairMatches, PairPixels, PAIRS};

/// The three pairs of a random scene seen through `lens`, with noise `sigma` px and a share of
/// gross outliers, keeping the points inside the image.
fn distorted_pairs(seed: u64, lens: &Division, sigma: f64, outliers: f64) -> Vec<PairPixels> {
    let mut r = rng(seed);
    let params = RandomSceneParams {
        n_points: 400,
        focal_range: (0.6, 1.5),
        ..Default::default()
    };
    let scene = random_scene(&mut r, &params);
    let (w, h) = params.image_size;
    let inside = |p: [f64; 2]| p[0] >= 0.0 && p[0] < w && p[1] >= 0.0 && p[1] < h;
    PAIRS
        .iter()
        .map(|&(i, j)| {
            let (a, b) = scene.matches(i, j, 0.0, &mut r);
            let kept: Vec<_> = a
                .iter()
                .zip(&b)
                .filter_map(|(p, q)| Some((lens.distort(*p)?, lens.distort(*q)?)))
                .filter(|(p, q)| inside(*p) && inside(*q))
                .collect();
            let mut noisy = |p: [f64; 2]| {
                let (dx, dy): (f64, f64) = (r.sample(StandardNormal), r.sample(StandardNormal));
                [p[0] + sigma * dx, p[1] + sigma * dy]
            };
            let mut m: Vec<_> = kept
                .into_iter()
                .map(|(p, q)| (noisy(p), noisy(q)))
                .collect();
            let n = (outliers * m.len() as f64) as usize;
            for pair in m.iter_mut().take(n) {
                pair.1 = [r.random_range(0.0..w), r.random_range(0.0..h)];
            }
            m.into_iter().unzip()
        })
        .collect()
}

fn lens(lambda: f64) -> Division {
    Division::new(lambda, [511.5, 383.5], half_diagonal(1024.0, 768.0)).unwrap()
}

fn estimate(
    pairs: &[PairPixels],
    opts: &DivisionOptions,
) -> threeview::distortion::DivisionEstimate {
    let views: Vec<_> = pairs
        .iter()
        .map(|(a, b)| PairMatches {
            points_i: a,
            points_j: b,
        })
        .collect();
    estimate_division(&views, [511.5, 383.5], half_diagonal(1024.0, 768.0), opts).unwrap()
}

#[test]
fn exact_matches_give_lambda_to_the_search_tolerance() {
    let opts = DivisionOptions {
        tolerance: 1e-8,
        ..Default::default()
    };
    for (seed, lambda) in [(1, -0.12), (2, -0.04), (3, 0.03)] {
        let est = estimate(&distorted_pairs(seed, &lens(lambda), 0.0, 0.0), &opts);
        assert!(
            (est.model.lambda - lambda).abs() < 1e-7,
            "{lambda}: {est:?}"
        );
        assert!(est.rms_px < 1e-6, "{est:?}");
        assert!(est.rms_px_pinhole > 100.0 * est.rms_px.max(1e-9), "{est:?}");
    }
}

#[test]
fn noisy_matches_with_outliers_give_lambda_within_its_uncertainty() {
    let mut worst: f64 = 0.0;
    for seed in 10..20 {
        let lambda = -0.15 + 0.02 * (seed - 10) as f64;
        let est = estimate(
            &distorted_pairs(seed, &lens(lambda), 0.5, 0.15),
            &DivisionOptions::default(),
        );
        let z = (est.model.lambda - lambda).abs() / est.lambda_std;
        worst = worst.max(z);
        assert!(est.lambda_std < 0.02, "{seed}: {est:?}");
        assert!(
            z < 4.0,
            "seed {seed}: lambda {} for {lambda}, {z:.1} standard deviations ({est:?})",
            est.model.lambda
        );
    }
    assert!(worst > 0.0);
}

#[test]
fn noise_above_the_least_threshold_leaves_the_stated_uncertainty_honest() {
    // At 1.5 px the default threshold (1.5 px) would cut the inliers' errors at one sigma.
    let mut z2 = Vec::new();
    for seed in 50..58 {
        let lambda = -0.12 + 0.03 * (seed - 50) as f64;
        let est = estimate(&distorted_pairs(seed, &lens(lambda), 1.5, 0.1), &DivisionOptions::default());
        let z = (est.model.lambda - lambda) / est.lambda_std;
        assert!(z.abs() < 4.0, "seed {seed}: lambda {} for {lambda}, {z:.1} sd ({est:?})", est.model.lambda);
        z2.push(z * z);
    }
    // Honest, not merely loose: the mean z^2 of an honest sd is ~1.
    let mean = z2.iter().sum::<f64>() / z2.len() as f64;
    assert!(mean > 0.05 && mean < 4.0, "mean z^2 {mean}");
}

#[test]
fn pairs_that_disagree_inflate_the_uncertainty() {
    let mut pairs = distorted_pairs(60, &lens(-0.10), 0.3, 0.0);
    let agreeing = estimate(&pairs, &DivisionOptions::default());
    assert!(agreeing.pair_dispersion < 3.0, "{agreeing:?}");
    // One pair from a pinhole camera among two of a strong barrel: no lens explains all three.
    pairs[2] = distorted_pairs(61, &lens(0.0), 0.3, 0.0).swap_remove(2);
    let mixed = estimate(&pairs, &DivisionOptions::default());
    assert!(mixed.pair_dispersion > 5.0, "{mixed:?}");
    // The standard deviation grows with the dispersion, as far as the truths' spread.
    assert!(mixed.lambda_std > 3.0 * agreeing.lambda_std, "{agreeing:?} {mixed:?}");
    assert!(mixed.lambda_std > 0.01, "{mixed:?}");
}

#[test]
fn a_pinhole_camera_gives_no_distortion() {
    let est = estimate(
        &distorted_pairs(30, &lens(0.0), 0.5, 0.1),
        &DivisionOptions::default(),
    );
    assert!(est.model.lambda.abs() < 3.0 * est.lambda_std, "{est:?}");
    assert!((est.rms_px - est.rms_px_pinhole).abs() < 0.01, "{est:?}");
}

#[test]
fn bad_options_and_points_are_typed_errors() {
    let pairs = distorted_pairs(40, &lens(-0.05), 0.5, 0.0);
    let views: Vec<_> = pairs
        .iter()
        .map(|(a, b)| PairMatches {
            points_i: a,
            points_j: b,
        })
        .collect();
    let c = [511.5, 383.5];
    let bad_range = DivisionOptions {
        range: (0.2, -0.2),
        ..Default::default()
    };
    assert!(matches!(
        estimate_division(&views, c, 640.0, &bad_range),
        Err(threeview::Error::InvalidInput { .. })
    ));
    assert!(matches!(
        estimate_division(&views, c, -1.0, &Default::default()),
        Err(threeview::Error::InvalidInput { .. })
    ));
    let short = [PairMatches {
        points_i: &pairs[0].0[..5],
        points_j: &pairs[0].1[..5],
    }];
    assert!(matches!(
        estimate_division(&short, c, 640.0, &Default::default()),
        Err(threeview::Error::InvalidInput { .. })
    ));
    let nan = vec![[f64::NAN, 0.0]; 20];
    let bad = [PairMatches {
        points_i: &nan,
        points_j: &nan,
    }];
    assert!(matches!(
        estimate_division(&bad, c, 640.0, &Default::default()),
        Err(threeview::Error::InvalidInput { .. })
    ));
}
