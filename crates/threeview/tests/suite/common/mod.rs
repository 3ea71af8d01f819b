//! Shared helpers of the integration tests: scenes, calls, error measures.
#![allow(dead_code)]

use nalgebra::{Matrix3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use threeview::simulate::{random_scene, RandomSceneParams, Scene};
use threeview::{decompose, ImageGeometry, Options, PairMatches, PairPixels, ThreeViewCameras, PAIRS};

pub fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

pub struct Observed {
    pub f: [Matrix3<f64>; 3],
    pub m: Vec<PairPixels>,
}

/// Fundamental matrices with random sign and scale, and matches with noise `sigma`.
pub fn observe(scene: &Scene, sigma: f64, rng: &mut StdRng) -> Observed {
    let f = scene.fundamentals().map(|f| {
        let s = if rng.random::<bool>() { 1.0 } else { -1.0 };
        f * s * 10f64.powf(rng.random_range(-3.0..3.0))
    });
    let m = PAIRS.iter().map(|&(i, j)| scene.matches(i, j, sigma, rng)).collect();
    Observed { f, m }
}

/// Matches with noise `sigma` and fundamental matrices fitted to them (8-point).
pub fn observe_noisy(scene: &Scene, sigma: f64, rng: &mut StdRng) -> Observed {
    let m: Vec<_> = PAIRS.iter().map(|&(i, j)| scene.matches(i, j, sigma, rng)).collect();
    let f = [0, 1, 2].map(|k| threeview::fundamental::eight_point(&m[k].0, &m[k].1).expect("8-point"));
    Observed { f, m }
}

pub fn run(scene: &Scene, obs: &Observed, opts: &Options) -> threeview::Result<ThreeViewCameras> {
    run_with(scene, &obs.f, obs, opts)
}

pub fn run_with(scene: &Scene, f: &[Matrix3<f64>; 3], obs: &Observed, opts: &Options) -> threeview::Result<ThreeViewCameras> {
    let (w, h) = scene.image_size;
    let geometry = ImageGeometry::from_sizes([(w, h); 3])?;
    let pm = |k: usize| PairMatches { points_i: &obs.m[k].0, points_j: &obs.m[k].1 };
    decompose([&f[0], &f[1], &f[2]], [pm(0), pm(1), pm(2)], &geometry, opts)
}

/// True scene expressed in the output convention: camera 0 the world, |C1| = 1.
pub struct Truth {
    pub rot: [Matrix3<f64>; 3],
    pub centre: [Vector3<f64>; 3],
    pub focal: [f64; 3],
}

pub fn truth(scene: &Scene) -> Truth {
    let c0 = &scene.cameras[0];
    let world_from_0 = c0.rotation.transpose();
    let centres = scene.cameras.map(|c| c0.rotation * (c.centre() - c0.centre()));
    let s = centres[1].norm();
    Truth {
        rot: scene.cameras.map(|c| c.rotation * world_from_0),
        centre: centres.map(|c| c / s),
        focal: scene.cameras.map(|c| c.focal_length),
    }
}

pub fn rot_err(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    threeview::geometry::rotation_angle(&(a * b.transpose()))
}

/// Largest error of a result against the truth: relative focal error, rotation angle
/// (radians), centre error (|C1| = 1 so it is relative).
pub fn max_errors(res: &ThreeViewCameras, t: &Truth) -> (f64, f64, f64) {
    let mut ef: f64 = 0.0;
    let mut er: f64 = 0.0;
    let mut et: f64 = 0.0;
    for i in 0..3 {
        let c = &res.cameras[i];
        ef = ef.max((c.focal_length - t.focal[i]).abs() / t.focal[i]);
        er = er.max(rot_err(&c.rotation, &t.rot[i]));
        et = et.max((c.centre() - t.centre[i]).norm());
    }
    (ef, er, et)
}

pub fn default_scene(seed: u64) -> Scene {
    random_scene(&mut rng(seed), &RandomSceneParams::default())
}
