//! Microseconds per optimal (EFNS, maximum-likelihood) F solve and per robust estimate
//! (`cargo bench --bench fundamental`).

use std::time::Instant;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use threeview::fundamental::{optimal_fundamental, OptimalOptions};
use threeview::ransac::{find_fundamental, RansacOptions};
use threeview::simulate::{random_scene, RandomSceneParams};

fn main() {
    for n in [100usize, 1000, 10_000] {
        let mut rng = StdRng::seed_from_u64(n as u64);
        let params = RandomSceneParams { n_points: n, ..RandomSceneParams::default() };
        let scenes: Vec<_> = (0..10).map(|_| random_scene(&mut rng, &params)).collect();
        let data: Vec<_> = scenes.iter().map(|s| s.matches(0, 1, 0.5, &mut rng)).collect();
        let reps = (20_000 / n).max(2);
        let mut times = vec![];
        let mut outer = vec![];
        let mut inner = vec![];
        for (a, b) in &data {
            let t = Instant::now();
            for _ in 0..reps {
                let r = optimal_fundamental(a, b, &OptimalOptions::default()).expect("solvable");
                outer.push(r.outer_iterations as f64);
                inner.push(r.efns_iterations as f64);
            }
            times.push(t.elapsed().as_secs_f64() * 1e6 / reps as f64);
        }
        times.sort_by(f64::total_cmp);
        outer.sort_by(f64::total_cmp);
        inner.sort_by(f64::total_cmp);
        println!(
            "rust EFNS (ML) F, {n:>6} points, 0.5 px noise: median {:9.1} us ({} outer, {} EFNS iterations)",
            times[times.len() / 2],
            outer[outer.len() / 2],
            inner[inner.len() / 2]
        );
        // Robust estimate with 30 % outliers.
        let mut rtimes = vec![];
        for (a, b) in &data {
            let mut b = b.clone();
            for p in b.iter_mut() {
                if rng.random::<f64>() < 0.3 {
                    *p = [rng.random_range(0.0..1024.0), rng.random_range(0.0..768.0)];
                }
            }
            let t = Instant::now();
            for _ in 0..reps.min(20) {
                find_fundamental(a, &b, &RansacOptions { threshold: 1.5, ..RansacOptions::default() }).expect("solvable");
            }
            rtimes.push(t.elapsed().as_secs_f64() * 1e6 / reps.min(20) as f64);
        }
        rtimes.sort_by(f64::total_cmp);
        println!("rust robust F (LO-RANSAC + EFNS), {n:>6} points, 30 % outliers: median {:9.1} us", rtimes[rtimes.len() / 2]);
    }
}
