//! The paper's simulated scene (Sec. 10, Fig. 7) and its Monte Carlo trial: only the pair 0-2
//! nearly fixates, the grid fills the frames, each image point is perturbed once.

use threeview::monte_carlo::{paper_options, trial, METHODS};
use threeview::simulate::{paper_scene, PaperSceneParams};
use threeview::SignRule;

#[test]
fn only_the_pair_0_2_is_nearly_fixating() {
    let scene = paper_scene(&PaperSceneParams::default());
    let d01 = scene.fixation_distance_px(0, 1);
    let d02 = scene.fixation_distance_px(0, 2);
    let d12 = scene.fixation_distance_px(1, 2);
    assert!(d02 > 1.0 && d02 < 15.0, "pair 0-2 should nearly fixate: {d02} px");
    assert!(d01 > 80.0 && d12 > 80.0, "pairs 0-1 and 1-2 should not fixate: {d01}, {d12} px");
    // Exact fixation at offset 0: the principal points are corresponding points.
    let exact = paper_scene(&PaperSceneParams { fixation_offset: 0.0, ..PaperSceneParams::default() });
    assert!(exact.fixation_distance_px(0, 2) < 1e-9);
}

#[test]
fn the_grid_fills_every_frame() {
    let scene = paper_scene(&PaperSceneParams::default());
    let (w, h) = scene.image_size;
    for i in 0..3 {
        let [x0, x1, y0, y1] = scene.footprint(i);
        assert!(x0 > 0.0 && x1 < w && y0 > 0.0 && y1 < h, "view {i}: grid leaves the frame {:?}", [x0, x1, y0, y1]);
        assert!(x1 - x0 > 0.6 * w && y1 - y0 > 0.6 * h, "view {i}: grid covers too little {:?}", [x0, x1, y0, y1]);
    }
}

#[test]
fn each_image_point_is_perturbed_once() {
    let scene = paper_scene(&PaperSceneParams::default());
    let t = trial(&scene, 1.0, 600.0, 7, true);
    let m = t.matches.expect("matches kept");
    // Pairs (0,1), (0,2), (1,2): image 0 in the first two, image 1 in the first and last,
    // image 2 in the last two, the same noisy points each time.
    assert_eq!(m[0].0, m[1].0);
    assert_eq!(m[0].1, m[2].0);
    assert_eq!(m[1].1, m[2].1);
    let exact: Vec<[f64; 2]> = scene.points.iter().map(|x| scene.project(0, x)).collect();
    let moved = m[0].0.iter().zip(&exact).filter(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]) > 1e-6).count();
    assert_eq!(moved, exact.len(), "every point of image 0 carries noise");
}

#[test]
fn the_papers_method_is_single_start_with_the_paper_sign_rule() {
    let o = paper_options();
    assert!(!o.focal.multi_start);
    assert_eq!(o.motion.sign_rule, SignRule::Paper);
    assert!(!o.motion.accelerate);
    assert_eq!(METHODS[1], "3view-paper");
}

#[test]
fn noise_free_trials_are_exact_for_every_method() {
    let scene = paper_scene(&PaperSceneParams::default());
    let t = trial(&scene, 0.0, 600.0, 1, false);
    for (name, m) in METHODS.iter().zip(&t.methods) {
        assert!(!m.failed, "{name} failed on exact data");
        let worst_f = m.focal.iter().filter(|v| v.is_finite()).fold(0.0f64, |a, v| a.max(v.abs()));
        let worst_angle = m.translation.iter().chain(&m.rotation).filter(|v| v.is_finite()).fold(0.0f64, |a, &v| a.max(v));
        assert!(worst_f < 1e-6 && worst_angle < 1e-6, "{name}: focal {worst_f} px, angle {worst_angle} deg");
    }
}
