//! Exact synthetic data: the three-view decomposition recovers the truth to rounding (worst of
//! 1,000 random scenes 6.5e-12 when written; asserted to 1e-10).

use crate::common::*;
use threeview::simulate::{random_scene, RandomSceneParams};
use threeview::Options;

#[test]
fn thousand_random_configurations_are_recovered_exactly() {
    let mut r = rng(7);
    let params = RandomSceneParams::default();
    let (mut worst_f, mut worst_r, mut worst_t) = (0.0f64, 0.0f64, 0.0f64);
    let mut total = 0;
    while total < 1000 {
        let scene = random_scene(&mut r, &params);
        let t = truth(&scene);
        // Every scene counts, nearly collinear centres and near fixations included.
        let obs = observe(&scene, 0.0, &mut r);
        let res = run(&scene, &obs, &Options::default()).expect("exact data must decompose");
        let (ef, er, et) = max_errors(&res, &t);
        worst_f = worst_f.max(ef);
        worst_r = worst_r.max(er);
        worst_t = worst_t.max(et);
        total += 1;
    }
    println!("worst of {total}: focal {worst_f:.2e}, rotation {worst_r:.2e} rad, centres {worst_t:.2e}");
    assert!(worst_f < 1e-10, "focal {worst_f}");
    assert!(worst_r < 1e-10, "rotation {worst_r}");
    assert!(worst_t < 1e-10, "centres {worst_t}");
}
