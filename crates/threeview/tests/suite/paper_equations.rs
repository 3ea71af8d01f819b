//! Checks of the paper's equations against independent forms.

use crate::common::*;
use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use threeview::focal::{minimise_equal, FocalCost, PairPolynomial};
use threeview::frame::paper_fundamental;
use threeview::simulate::{random_scene, RandomSceneParams};
use threeview::ImageGeometry;

/// Eq. (4) against its meaning: with M = (I + x kk^T) F (I + y kk^T) F^T,
/// K(x, y) = tr(M^2) - tr(M)^2 / 2.
fn trace_form(f: &Matrix3<f64>, x: f64, y: f64) -> f64 {
    let dx = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 1.0 + x));
    let dy = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 1.0 + y));
    let m = dx * f * dy * f.transpose();
    (m * m).trace() - 0.5 * m.trace().powi(2)
}

fn rank2(f: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = f.svd(true, true);
    let mut s = svd.singular_values;
    s[2] = 0.0;
    let f = svd.u.unwrap() * Matrix3::from_diagonal(&s) * svd.v_t.unwrap();
    f / f.norm()
}

#[test]
fn eq4_equals_the_trace_form_and_is_nonnegative_only_above_minus_one() {
    let mut r = rng(11);
    let mut negative_below = 0;
    for _ in 0..500 {
        let f = rank2(&Matrix3::from_fn(|_, _| r.random_range(-1.0..1.0)));
        let poly = PairPolynomial::from_fundamental(&f);
        for _ in 0..10 {
            let (x, y) = (r.random_range(-3.0..3.0), r.random_range(-3.0..3.0));
            let (a, b) = (poly.value(x, y), trace_form(&f, x, y));
            assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "Eq. (4) {a} vs trace form {b}");
            if x > -1.0 && y > -1.0 {
                assert!(a >= -1e-12, "K must be >= 0 for x, y > -1, got {a} at ({x}, {y})");
            } else if a < -1e-9 {
                negative_below += 1;
            }
        }
    }
    assert!(negative_below > 0, "K should take negative values somewhere below -1");
}

#[test]
fn eq4_vanishes_at_the_true_focal_lengths() {
    let mut r = rng(12);
    for _ in 0..200 {
        let scene = random_scene(&mut r, &RandomSceneParams::default());
        let g = ImageGeometry::from_sizes([scene.image_size; 3]).unwrap();
        let f = scene.fundamental(0, 1);
        let fp = paper_fundamental(&f, &g.principal_points[0], &g.principal_points[1], g.f0, "F").unwrap();
        let x = (g.f0 / scene.cameras[0].focal_length).powi(2) - 1.0;
        let y = (g.f0 / scene.cameras[1].focal_length).powi(2) - 1.0;
        let (v, grad, _) = PairPolynomial::from_fundamental(&fp).eval(x, y);
        assert!(v.abs() < 1e-13 && grad[0].abs() < 1e-12 && grad[1].abs() < 1e-12, "K={v} grad={grad:?}");
    }
}

#[test]
fn eq7_minimum_matches_a_dense_search() {
    let mut r = rng(13);
    let mut solved = 0;
    for _ in 0..100 {
        let p = RandomSceneParams { focal_range: (1.0, 1.0), ..RandomSceneParams::default() };
        let scene = random_scene(&mut r, &p);
        let g = ImageGeometry::from_sizes([scene.image_size; 3]).unwrap();
        let obs = observe(&scene, 0.0, &mut r);
        // Noisy F from noisy matches is the fundamental-matrix module's job; perturb F directly.
        let fp: Vec<Matrix3<f64>> = threeview::PAIRS
            .iter()
            .enumerate()
            .map(|(k, &(i, j))| {
                let exact = paper_fundamental(&obs.f[k], &g.principal_points[i], &g.principal_points[j], g.f0, "F").unwrap();
                rank2(&(exact + Matrix3::from_fn(|_, _| r.random_range(-1e-3..1e-3))))
            })
            .collect();
        let cost = FocalCost::new(&fp[0], &fp[1], &fp[2]);
        let sol = minimise_equal(&cost);
        let eval = |x: f64| cost.eval(&Vector3::repeat(x)).0;
        let mut best = (f64::INFINITY, 0.0);
        let mut x = -0.999;
        while x < 5.0 {
            let v = eval(x);
            if v < best.0 {
                best = (v, x);
            }
            x += 1e-4;
        }
        match sol {
            Ok(sol) => {
                assert!(sol.cost <= best.0 + 1e-15, "Eq. (7) minimum {} above grid {}", sol.cost, best.0);
                assert!((sol.x[0] - best.1).abs() < 2e-4, "x {} vs grid {}", sol.x[0], best.1);
                solved += 1;
            }
            Err(threeview::Error::ImaginaryFocalLength { .. }) => {
                assert!(best.1 < -0.99, "imaginary reported but the grid minimum is at x = {}", best.1);
            }
            Err(e) => panic!("unexpected error {e}"),
        }
    }
    assert!(solved >= 50, "only {solved} of 100 had a real equal focal length");
}
