//! The motion stage: fixation, acceleration, sign rules, noise.

use crate::common::*;
use nalgebra::{Vector2, Vector3};
use rand::rngs::StdRng;
use rand::Rng;
use threeview::simulate::{camera_looking_at, random_scene, RandomSceneParams, Scene};
use threeview::{two_view, Error, ImageGeometry, Options, PairMatches, SignRule, ThreeViewCameras};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn fixating(r: &mut StdRng, fixate: [bool; 3]) -> Scene {
    let p = RandomSceneParams { fixate, ..RandomSceneParams::default() };
    random_scene(r, &p)
}

fn two_view_pair(scene: &Scene, obs: &Observed, k: usize) -> threeview::Result<threeview::TwoViewCameras> {
    let g = ImageGeometry::from_sizes([scene.image_size; 3]).unwrap();
    let (i, j) = threeview::PAIRS[k];
    let m = PairMatches { points_i: &obs.m[k].0, points_j: &obs.m[k].1 };
    two_view(&obs.f[k], m, [g.principal_points[i], g.principal_points[j]], g.f0, (i, j))
}

#[test]
fn exactly_fixating_pair_defeats_two_view_but_not_three_view() {
    let mut r = rng(21);
    for _ in 0..200 {
        let scene = fixating(&mut r, [true, false, true]);
        let obs = observe(&scene, 0.0, &mut r);
        let res = run(&scene, &obs, &Options::default()).expect("three-view must solve a fixating pair");
        let (ef, er, et) = max_errors(&res, &truth(&scene));
        assert!(ef < 1e-8 && er < 1e-8 && et < 1e-8, "errors {ef:e} {er:e} {et:e}");
        match two_view_pair(&scene, &obs, 1) {
            Err(Error::DegenerateConfiguration { .. }) => {}
            other => panic!("two-view on the fixating pair 02 must be degenerate, got {other:?}"),
        }
        assert!(two_view_pair(&scene, &obs, 0).is_ok(), "the non-fixating pair 01 is solvable");
    }
}

#[test]
fn nearly_fixating_pair_with_noise_three_view_beats_two_view() {
    let mut r = rng(22);
    let (mut e3, mut e2) = (vec![], vec![]);
    let mut two_view_failures = 0;
    for _ in 0..200 {
        let scene = fixating(&mut r, [true, false, true]);
        let t = truth(&scene);
        let obs = observe_noisy(&scene, 0.3, &mut r);
        let Ok(res) = run(&scene, &obs, &Options::default()) else { continue };
        let err3 = ((res.cameras[0].focal_length - t.focal[0]) / t.focal[0]).abs();
        let err2 = match two_view_pair(&scene, &obs, 1) {
            Ok(tv) => ((tv.focal_lengths[0] - t.focal[0]) / t.focal[0]).abs(),
            Err(_) => {
                two_view_failures += 1;
                1.0 // the paper's convention: a failure counts as f = 0
            }
        };
        e3.push(err3);
        e2.push(err2);
    }
    let (m3, m2) = (median(e3.clone()), median(e2.clone()));
    println!("camera-0 focal error, fixating pair 02, sigma 0.3: three-view {m3:.4}, two-view(02) {m2:.4}, two-view failures {two_view_failures}/{}", e2.len());
    assert!(e3.len() >= 150, "three-view solved only {} of 200", e3.len());
    assert!(m3 * 3.0 < m2, "three-view {m3} should be far better than two-view {m2}");
}

#[test]
fn simultaneous_fixation_makes_the_focal_hessian_singular() {
    let mut r = rng(23);
    let (mut solved, mut degenerate) = (0, 0);
    for _ in 0..50 {
        let scene = fixating(&mut r, [true, true, true]);
        let obs = observe(&scene, 0.0, &mut r);
        match run(&scene, &obs, &Options::default()) {
            Ok(res) => {
                solved += 1;
                let ev = res.diagnostics.focal.hessian_eigenvalues;
                assert!(ev[0].abs() < 1e-9 * ev[2], "Hessian eigenvalues {ev:?} should include ~0");
                assert!(res.diagnostics.focal.condition > 1e8);
            }
            // Along the valley of minima the descent can also reach the boundary x = -1 or stall.
            Err(Error::DegenerateConfiguration { .. } | Error::ImaginaryFocalLength { .. } | Error::NotConverged { .. }) => degenerate += 1,
            Err(e) => panic!("a simultaneous fixation must be solved (singular Hessian) or reported degenerate, got {e:?}"),
        }
        let generic = default_scene(r.random());
        let obs = observe(&generic, 0.0, &mut r);
        let res = run(&generic, &obs, &Options::default()).unwrap();
        assert!(res.diagnostics.focal.hessian_eigenvalues[0] > 0.0);
    }
    println!("simultaneous fixation: {solved} solved with a singular Hessian, {degenerate} reported degenerate, imaginary or not converged");
    assert!(solved >= 35, "only {solved} of 50 simultaneous fixations reached the Hessian check ({degenerate} degenerate)");
}

fn well_conditioned(res: &ThreeViewCameras) -> bool {
    res.diagnostics.min_centre_angle_deg > 10.0
}

#[test]
fn acceleration_reaches_the_plain_fixed_point_in_fewer_sweeps() {
    let mut r = rng(24);
    let (mut fast, mut slow) = (vec![], vec![]);
    for _ in 0..300 {
        let scene = default_scene(r.random());
        let obs = observe_noisy(&scene, 1.0, &mut r);
        let Ok(a) = run(&scene, &obs, &Options::default()) else { continue };
        if !well_conditioned(&a) {
            continue;
        }
        let mut o = Options::default();
        o.motion.accelerate = false;
        o.motion.max_iterations = 100_000;
        let p = run(&scene, &obs, &o).expect("the plain alternation converges where the accelerated one did");
        let (ma, mp) = (&a.diagnostics.motion, &p.diagnostics.motion);
        assert!((ma.r1 - mp.r1).amax() < 1e-10 && (ma.r2 - mp.r2).amax() < 1e-10, "different fixed points");
        assert!((ma.t1 - mp.t1).amax() < 1e-10 && (ma.t2 - mp.t2).amax() < 1e-10, "different translations");
        fast.push(ma.iterations as f64);
        slow.push(mp.iterations as f64);
    }
    let (mf, ms) = (median(fast.clone()), median(slow.clone()));
    println!("sweeps to 1e-13 on sigma = 1 px data ({} scenes): accelerated median {mf}, plain median {ms}, plain max {}", fast.len(), slow.iter().cloned().fold(0.0, f64::max));
    assert!(fast.len() > 200);
    assert!(mf * 2.0 <= ms, "acceleration should at least halve the sweeps: {mf} vs {ms}");
}

/// Three cameras whose centres make an angle of `angle_deg` at camera 0 (0 = collinear).
fn near_collinear(r: &mut StdRng, angle_deg: f64) -> Scene {
    let pp = Vector2::new(511.5, 383.5);
    let c0 = Vector3::new(0.0, 0.0, -4.0);
    let c1 = c0 + Vector3::x() * r.random_range(0.5..1.0);
    let a = angle_deg.to_radians();
    let c2 = c0 + Vector3::new(a.cos(), a.sin(), 0.0) * r.random_range(1.2..2.0);
    let cameras = [c0, c1, c2].map(|c| {
        let target = Vector3::new(r.random_range(-0.3..0.3), r.random_range(-0.3..0.3), 0.0);
        camera_looking_at(1024.0 * r.random_range(0.6..1.5), pp, c, target, 0.1)
    });
    let points = (0..80).map(|_| Vector3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0))).collect();
    Scene { cameras, image_size: (1024.0, 768.0), points }
}

/// Counts (solved, solved with a baseline pointing the wrong way).
fn sign_errors(r: &mut StdRng, angle_deg: f64, sigma: f64, rule: SignRule, n: usize) -> (usize, usize) {
    let mut o = Options::default();
    o.motion.sign_rule = rule;
    let (mut solved, mut wrong) = (0, 0);
    for _ in 0..n {
        let scene = near_collinear(r, angle_deg);
        let t = truth(&scene);
        let obs = if sigma > 0.0 { observe_noisy(&scene, sigma, r) } else { observe(&scene, 0.0, r) };
        if let Ok(res) = run(&scene, &obs, &o) {
            solved += 1;
            if (1..3).any(|i| res.cameras[i].centre().dot(&t.centre[i]) < 0.0) {
                wrong += 1;
            }
        }
    }
    (solved, wrong)
}

#[test]
fn cheirality_signs_survive_nearly_collinear_centres_where_rule_1_breaks() {
    for (angle, sigma) in [(0.0, 0.5), (0.5, 1.0), (1.0, 1.0), (2.0, 1.0), (5.0, 1.0), (20.0, 1.0)] {
        let (sp, wp) = sign_errors(&mut rng(25), angle, sigma, SignRule::Paper, 200);
        let (sc, wc) = sign_errors(&mut rng(25), angle, sigma, SignRule::Cheirality, 200);
        println!("centres at {angle} deg, sigma {sigma}: paper rules {wp} wrong of {sp} solved; cheirality {wc} wrong of {sc}");
        assert_eq!(wc, 0, "cheirality signs must be right at {angle} deg");
        assert!(sc >= 150, "cheirality solved only {sc}");
        if angle <= 1.0 {
            assert!(wp > 0, "Rule 1 is expected to reverse some baselines at {angle} deg");
        }
    }
    // Exact data: both rules are right even close to collinearity.
    for rule in [SignRule::Paper, SignRule::Cheirality] {
        let (s, w) = sign_errors(&mut rng(26), 2.0, 0.0, rule, 100);
        assert_eq!((s, w), (100, 0), "{rule:?} on exact data");
    }
}

#[test]
fn paper_and_cheirality_rules_agree_on_general_configurations() {
    let mut r = rng(27);
    let mut paper = Options::default();
    paper.motion.sign_rule = SignRule::Paper;
    let mut compared = 0;
    for _ in 0..300 {
        let scene = default_scene(r.random());
        let obs = observe_noisy(&scene, 0.5, &mut r);
        let (Ok(a), Ok(b)) = (run(&scene, &obs, &Options::default()), run(&scene, &obs, &paper)) else { continue };
        if !well_conditioned(&a) {
            continue;
        }
        for i in 0..3 {
            assert!((a.cameras[i].rotation - b.cameras[i].rotation).amax() < 1e-9);
            assert!((a.cameras[i].centre() - b.cameras[i].centre()).amax() < 1e-9);
        }
        compared += 1;
    }
    assert!(compared > 200, "compared {compared}");
}

#[test]
fn errors_grow_smoothly_with_noise() {
    let sigmas = [0.125, 0.25, 0.5, 1.0, 2.0];
    let mut med = vec![];
    for &s in &sigmas {
        let mut r = rng(28);
        let mut errs = vec![];
        for _ in 0..300 {
            let scene = default_scene(r.random());
            let obs = observe_noisy(&scene, s, &mut r);
            if let Ok(res) = run(&scene, &obs, &Options::default()) {
                errs.push(max_errors(&res, &truth(&scene)).1.to_degrees());
            }
        }
        med.push(median(errs));
    }
    println!("median worst rotation error (deg) at sigma {sigmas:?}: {med:.4?}");
    for k in 1..med.len() {
        let ratio = med[k] / med[k - 1];
        assert!((1.3..3.0).contains(&ratio), "doubling sigma changed the error by {ratio}");
    }
}

#[test]
fn relative_pose_with_known_focal_lengths_is_exact_even_for_a_fixating_pair() {
    let mut r = rng(23);
    for _ in 0..100 {
        let scene = fixating(&mut r, [true, false, true]);
        let obs = observe(&scene, 0.0, &mut r);
        let g = ImageGeometry::from_sizes([scene.image_size; 3]).unwrap();
        for (k, &(i, j)) in threeview::PAIRS.iter().enumerate() {
            let (ci, cj) = (&scene.cameras[i], &scene.cameras[j]);
            let m = PairMatches { points_i: &obs.m[k].0, points_j: &obs.m[k].1 };
            let focal = [ci.focal_length, cj.focal_length];
            let pose = threeview::relative_pose(&obs.f[k], m, [g.principal_points[i], g.principal_points[j]], focal, g.f0, (i, j))
                .expect("known focal lengths always give a pose");
            let rel = cj.rotation * ci.rotation.transpose();
            let t = (cj.translation - rel * ci.translation).normalize();
            assert!((pose.rotation - rel).norm() < 1e-8 && (pose.translation - t).norm() < 1e-8, "pair {k}");
        }
    }
}
