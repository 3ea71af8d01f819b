//! Points per second of optimal correction + triangulation (`cargo bench`), three-view and
//! two-view, single-threaded and on all cores. OpenCV's `correctMatches` is timed beside the
//! two-view case by `bench/bench_points.py`.

use std::time::Instant;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use threeview::points::{correct_and_triangulate, Observation, PointOptions};
use threeview::simulate::{random_scene, RandomSceneParams};

fn main() {
    let mut rng = StdRng::seed_from_u64(3);
    let scene = random_scene(&mut rng, &RandomSceneParams::default());
    let n = 200_000;
    let mut make = |views: [bool; 3]| -> Vec<Observation> {
        (0..n)
            .map(|_| {
                let x = nalgebra::Vector3::new(rng.random_range(-0.8..0.8), rng.random_range(-0.8..0.8), rng.random_range(-0.8..0.8));
                [0, 1, 2].map(|i| {
                    views[i].then(|| {
                        let p = scene.project(i, &x);
                        let (a, b): (f64, f64) = (rng.sample(StandardNormal), rng.sample(StandardNormal));
                        [p[0] + a, p[1] + b]
                    })
                })
            })
            .collect()
    };
    let three = make([true, true, true]);
    let two = make([true, true, false]);
    let threads = rayon::current_num_threads();
    for (label, obs) in [("three-view", &three), ("two-view", &two)] {
        for (parallel, uncorrected_error) in [(false, false), (true, false), (false, true), (true, true)] {
            let opts = PointOptions { parallel, uncorrected_error, ..PointOptions::default() };
            let mut best = f64::INFINITY;
            for _ in 0..3 {
                let t = Instant::now();
                let pts = correct_and_triangulate(&scene.cameras, obs, &opts).expect("valid input");
                best = best.min(t.elapsed().as_secs_f64());
                assert_eq!(pts.len(), n);
            }
            let rate = n as f64 / best / 1e6;
            let mode = if parallel { format!("{threads} threads") } else { "1 thread".into() };
            let extra = if uncorrected_error { " + uncorrected error" } else { "" };
            println!("rust {label} correction + triangulation{extra}, {mode}: {rate:.2} M points/s ({n} points, best of 3)");
        }
    }
}
