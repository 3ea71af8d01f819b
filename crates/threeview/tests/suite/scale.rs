//! The baselines' relative scale from three-view tracks (`scale::rescale_from_tracks`).


use nalgebra::{Vector2, Vector3};
use threeview::geometry::rotation_exp;
use rand::Rng;
use threeview::scale::rescale_from_tracks;
use threeview::simulate::{random_scene, RandomSceneParams};
use threeview::{Camera, Error};

/// The scene's cameras in threeview's gauge (camera 0 = world, |C1 - C0| = 1).
fn gauge(cameras: &[Camera; 3]) -> [Camera; 3] {
    let (r0, c0) = (cameras[0].rotation, cameras[0].centre());
    let s = (cameras[1].centre() - c0).norm();
    cameras.map(|c| {
        let rotation = c.rotation * r0.transpose();
        Camera { rotation, translation: -(rotation * (r0 * (c.centre() - c0) / s)), ..c }
    })
}

/// Camera `free` moved along its baseline from `anchor` by `factor` and turned by `turn` (rad).
fn moved(cameras: &[Camera; 3], free: usize, anchor: usize, factor: f64, turn: Vector3<f64>) -> [Camera; 3] {
    let (ca, cf) = (cameras[anchor].centre(), cameras[free].centre());
    let mut out = *cameras;
    out[free].rotation = rotation_exp(&turn) * cameras[free].rotation;
    out[free].translation = -(out[free].rotation * (ca + (cf - ca) * factor));
    out
}

#[test]
fn a_wrong_distance_and_rotation_are_recovered_exactly_from_exact_tracks() {
    let mut rng = crate::common::rng(41);
    for trial in 0..50 {
        let scene = random_scene(&mut rng, &RandomSceneParams::default());
        let truth = gauge(&scene.cameras);
        let tracks: Vec<[Vector2<f64>; 3]> =
            scene.points.iter().map(|x| [0, 1, 2].map(|v| Vector2::from(scene.project(v, x)))).collect();
        for (free, anchor) in [(2, 1), (2, 0), (1, 2)] {
            let factor = rng.random_range(0.4..2.5);
            let turn = Vector3::from_fn(|_, _| rng.random_range(-0.02..0.02));
            let start = gauge(&moved(&scene.cameras, free, anchor, factor, turn));
            let (got, fit) = rescale_from_tracks(&start, free, anchor, &tracks, 2.0).expect("solvable");
            assert!(fit.inliers == tracks.len(), "trial {trial}: {fit:?}");
            for (g, t) in got.iter().zip(&truth) {
                assert!((g.centre() - t.centre()).norm() < 1e-8, "trial {trial} ({free}, {anchor}): {fit:?}");
                assert!((g.rotation - t.rotation).norm() < 1e-9);
            }
        }
    }
}

#[test]
fn bad_arguments_are_typed_errors() {
    let mut rng = crate::common::rng(42);
    let scene = random_scene(&mut rng, &RandomSceneParams::default());
    let tracks: Vec<[Vector2<f64>; 3]> = scene.points.iter().map(|x| [0, 1, 2].map(|v| Vector2::from(scene.project(v, x)))).collect();
    let cams = gauge(&scene.cameras);
    assert!(matches!(rescale_from_tracks(&cams, 2, 2, &tracks, 2.0), Err(Error::InvalidInput { .. })));
    assert!(matches!(rescale_from_tracks(&cams, 3, 1, &tracks, 2.0), Err(Error::InvalidInput { .. })));
    assert!(matches!(rescale_from_tracks(&cams, 2, 1, &tracks, f64::NAN), Err(Error::InvalidInput { .. })));
    assert!(matches!(rescale_from_tracks(&cams, 2, 1, &tracks[..5], 2.0), Err(Error::TooFewMatches { got: 5, .. })));
    // Tracks that agree with no distance: the third view's observations are shuffled.
    let mut shuffled = tracks.clone();
    let n = shuffled.len();
    for k in 0..n {
        shuffled[k][2] = tracks[(k * 7 + 3) % n][2];
    }
    assert!(rescale_from_tracks(&cams, 2, 1, &shuffled, 0.5).is_err());
}
