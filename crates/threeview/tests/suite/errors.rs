//! Every error path of the public API returns a typed error naming the problem.

use crate::common::*;
use nalgebra::{Matrix3, Vector2};
use rand::Rng;
use threeview::{decompose, two_view_focal_lengths, Error, ImageGeometry, Options, PairMatches};

fn setup() -> (threeview::simulate::Scene, Observed) {
    let scene = default_scene(31);
    let obs = observe(&scene, 0.0, &mut rng(31));
    (scene, obs)
}

fn invalid_argument(res: threeview::Result<threeview::ThreeViewCameras>) -> (String, String) {
    match res {
        Err(Error::InvalidInput { argument, problem }) => (argument, problem),
        other => panic!("expected InvalidInput, got {other:?}"),
    }
}

#[test]
fn malformed_fundamental_matrices_are_rejected_by_name() {
    let (scene, obs) = setup();
    // Rank 3 where it matters, in the f0-normalised frame: A^-T A^-1 is the identity there.
    let g = ImageGeometry::from_sizes([scene.image_size; 3]).unwrap();
    let a_inv = threeview::frame::pixel_from_paper(&g.principal_points[0], g.f0).try_inverse().unwrap();
    let cases: [(usize, Matrix3<f64>, &str); 4] = [
        (0, Matrix3::repeat(f64::NAN), "NaN"),
        (1, Matrix3::zeros(), "zero"),
        (2, a_inv.transpose() * a_inv, "far from rank 2"),
        (0, Matrix3::from_fn(|i, j| ((i + 1) * (j + 1)) as f64), "rank <= 1"),
    ];
    for (k, bad, what) in cases {
        let mut f = obs.f;
        f[k] = bad;
        let (arg, problem) = invalid_argument(run_with(&scene, &f, &obs, &Options::default()));
        assert_eq!(arg, ["F01", "F02", "F12"][k]);
        assert!(problem.contains(what), "{problem} should mention {what}");
    }
}

#[test]
fn bad_matches_are_rejected() {
    let (scene, mut obs) = setup();
    obs.m[1].0.truncate(4);
    obs.m[1].1.truncate(4);
    match run(&scene, &obs, &Options::default()) {
        Err(Error::TooFewMatches { pair: (0, 2), got: 4, needed: 5 }) => {}
        other => panic!("expected TooFewMatches for pair (0, 2), got {other:?}"),
    }
    let (_, mut obs) = setup();
    obs.m[2].1.pop();
    let (arg, problem) = invalid_argument(run(&scene, &obs, &Options::default()));
    assert_eq!(arg, "matches12");
    assert!(problem.contains("points in image 1"), "{problem}");
    let (_, mut obs) = setup();
    obs.m[0].0[3][1] = f64::INFINITY;
    let (arg, problem) = invalid_argument(run(&scene, &obs, &Options::default()));
    assert_eq!(arg, "matches01");
    assert!(problem.contains("point 3"), "{problem}");
}

#[test]
fn bad_image_geometry_is_rejected() {
    let (_, obs) = setup();
    let pm = |k: usize| PairMatches { points_i: &obs.m[k].0, points_j: &obs.m[k].1 };
    let mut g = ImageGeometry::from_sizes([(1024.0, 768.0); 3]).unwrap();
    g.f0 = -1.0;
    let r = decompose([&obs.f[0], &obs.f[1], &obs.f[2]], [pm(0), pm(1), pm(2)], &g, &Options::default());
    assert_eq!(invalid_argument(r).0, "f0");
    let mut g = ImageGeometry::from_sizes([(1024.0, 768.0); 3]).unwrap();
    g.principal_points[2] = Vector2::new(f64::NAN, 0.0);
    let r = decompose([&obs.f[0], &obs.f[1], &obs.f[2]], [pm(0), pm(1), pm(2)], &g, &Options::default());
    assert_eq!(invalid_argument(r).0, "principal_points[2]");
    assert!(matches!(ImageGeometry::from_sizes([(0.0, 768.0), (1.0, 1.0), (5.0, 5.0)]), Err(Error::InvalidInput { .. })));
}

/// Random (inconsistent) rank-2 fundamental matrices: every call returns finite cameras or a
/// typed error, never NaN, and imaginary focal lengths are reported with the camera.
#[test]
fn inconsistent_fundamental_matrices_give_typed_errors_never_nan() {
    let (scene, obs) = setup();
    let mut r = rng(32);
    let (mut imaginary, mut ok) = (0, 0);
    let mut cameras_named = [false; 3];
    for _ in 0..2000 {
        let f = [0, 1, 2].map(|_| {
            let m = Matrix3::from_fn(|_, _| r.random_range(-1.0..1.0));
            let svd = m.svd(true, true);
            let mut s = svd.singular_values;
            s[2] = 0.0;
            svd.u.unwrap() * Matrix3::from_diagonal(&s) * svd.v_t.unwrap() * 1e-6
        });
        match run_with(&scene, &f, &obs, &Options::default()) {
            Ok(res) => {
                ok += 1;
                for c in &res.cameras {
                    assert!(c.focal_length.is_finite() && c.focal_length > 0.0);
                    assert!(c.rotation.iter().chain(c.translation.iter()).all(|v| v.is_finite()));
                }
            }
            Err(Error::ImaginaryFocalLength { camera, .. }) => {
                imaginary += 1;
                cameras_named[camera] = true;
            }
            Err(Error::DegenerateConfiguration { .. } | Error::NotConverged { .. }) => {}
            Err(e) => panic!("unexpected error kind {e}"),
        }
    }
    println!("random F triples: {ok} solved, {imaginary} imaginary");
    assert!(imaginary > 0 && cameras_named.iter().all(|&b| b), "imaginary focal lengths must be reported per camera");
}

#[test]
fn two_view_reports_imaginary_focal_lengths_with_the_camera() {
    let mut r = rng(33);
    let pp = Vector2::new(511.5, 383.5);
    let mut seen = [false; 2];
    for _ in 0..2000 {
        let m = Matrix3::from_fn(|_, _| r.random_range(-1.0..1.0));
        let svd = m.svd(true, true);
        let mut s = svd.singular_values;
        s[2] = 0.0;
        let f = svd.u.unwrap() * Matrix3::from_diagonal(&s) * svd.v_t.unwrap();
        match two_view_focal_lengths(&f, &pp, &pp, 1024.0) {
            Ok([a, b]) => assert!(a.is_finite() && b.is_finite() && a > 0.0 && b > 0.0),
            Err(Error::ImaginaryFocalLength { camera, .. }) => seen[camera] = true,
            Err(Error::DegenerateConfiguration { .. }) => {}
            Err(e) => panic!("unexpected {e}"),
        }
    }
    assert_eq!(seen, [true, true]);
}
