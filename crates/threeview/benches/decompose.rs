//! Median time of one three-view decomposition (focal lengths and motion), `cargo bench`.
//!
//! Data: random scenes (three different focal lengths), 100 matches per pair with 0.5 px
//! noise, F from the normalised 8-point method; and the same scenes with exact F. The Python
//! side and the peer (poselib) are timed by `bench/bench_decompose.py`.

use std::hint::black_box;
use std::time::Instant;

use rand::rngs::StdRng;
use rand::SeedableRng;
use threeview::simulate::{random_scene, RandomSceneParams};
use threeview::{decompose, ImageGeometry, Options, PairMatches, PairPixels, PAIRS};

struct Problem {
    f: [nalgebra::Matrix3<f64>; 3],
    m: Vec<PairPixels>,
    g: ImageGeometry,
}

fn problems(sigma: f64, n: usize) -> Vec<Problem> {
    let mut rng = StdRng::seed_from_u64(1);
    let params = RandomSceneParams { n_points: 100, ..RandomSceneParams::default() };
    let mut out = Vec::new();
    while out.len() < n {
        let scene = random_scene(&mut rng, &params);
        let m: Vec<_> = PAIRS.iter().map(|&(i, j)| scene.matches(i, j, sigma, &mut rng)).collect();
        let f = if sigma > 0.0 {
            let est: Vec<_> = m.iter().filter_map(|(a, b)| threeview::fundamental::eight_point(a, b).ok()).collect();
            if est.len() < 3 {
                continue;
            }
            [est[0], est[1], est[2]]
        } else {
            scene.fundamentals()
        };
        let g = ImageGeometry::from_sizes([scene.image_size; 3]).unwrap();
        let p = Problem { f, m, g };
        if solve(&p).is_ok() {
            out.push(p);
        }
    }
    out
}

fn solve(p: &Problem) -> threeview::Result<threeview::ThreeViewCameras> {
    let pm = |k: usize| PairMatches { points_i: &p.m[k].0, points_j: &p.m[k].1 };
    decompose([&p.f[0], &p.f[1], &p.f[2]], [pm(0), pm(1), pm(2)], &p.g, &Options::default())
}

/// Median over the problems, and 90th percentile, of each problem's best of `reps` timed calls:
/// the best of a problem's repetitions is its cost without preemption by other processes.
fn median_us(ps: &[Problem], reps: usize) -> (f64, f64) {
    let mut times = Vec::with_capacity(ps.len());
    for p in ps {
        let mut best = f64::INFINITY;
        for _ in 0..reps {
            let t = Instant::now();
            black_box(solve(black_box(p)).ok());
            best = best.min(t.elapsed().as_secs_f64() * 1e6);
        }
        times.push(best);
    }
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], times[times.len() * 9 / 10])
}

fn main() {
    // `cargo bench --bench decompose -- --json`: one JSON object per line for bench/bench_decompose.py.
    // `-- exact` or `-- noisy` runs one case (for profiling it alone).
    let args: Vec<String> = std::env::args().skip(1).collect();
    let json = args.iter().any(|a| a == "--json");
    let only: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    for (key, label, sigma) in [("exact", "exact F", 0.0), ("noisy", "noisy F (0.5 px, 8-point)", 0.5)] {
        if !only.is_empty() && !only.iter().any(|a| a.as_str() == key) {
            continue;
        }
        let ps = problems(sigma, 500);
        let (med, p90) = median_us(&ps, 20);
        if json {
            println!(r#"{{"case": "{key}", "median_us": {med:.3}, "p90_us": {p90:.3}, "problems": {}}}"#, ps.len());
        } else {
            println!("rust decompose, {label}, 100 matches/pair: median {med:.2} us, p90 {p90:.2} us ({} problems, best of 20 reps each)", ps.len());
        }
    }
}
