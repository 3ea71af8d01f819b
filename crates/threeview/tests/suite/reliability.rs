//! Degenerate configurations are flagged by the diagnostics and reported unreliable; generic
//! scenes are not.

use crate::common::*;
use nalgebra::{Vector2, Vector3};
use rand::rngs::StdRng;
use rand::Rng;
use threeview::simulate::{camera_looking_at, random_scene, RandomSceneParams, Scene};
use threeview::{Error, Options, ThreeViewCameras, Warning};

const SIZE: (f64, f64) = (1024.0, 768.0);

fn pp() -> Vector2<f64> {
    Vector2::new((SIZE.0 - 1.0) / 2.0, (SIZE.1 - 1.0) / 2.0)
}

fn cloud(r: &mut StdRng, n: usize) -> Vec<Vector3<f64>> {
    (0..n).map(|_| Vector3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0))).collect()
}

fn focal(r: &mut StdRng) -> f64 {
    1024.0 * r.random_range(0.6..1.6)
}

fn scene(cameras: [threeview::Camera; 3], points: Vec<Vector3<f64>>) -> Scene {
    Scene { cameras, image_size: SIZE, points }
}

/// Outcome of one degenerate trial: a typed error, or a result flagged by `flag`.
#[derive(Default, Debug)]
struct Tally {
    flagged: usize,
    errors: usize,
}

fn judge(res: threeview::Result<ThreeViewCameras>, flag: impl Fn(&Warning) -> bool, tally: &mut Tally) {
    match res {
        Ok(res) => {
            assert!(!res.reliable, "a degenerate configuration was reported reliable: {:?}", res.diagnostics);
            assert!(res.warnings.iter().any(flag), "expected warning missing: {:?}", res.warnings);
            tally.flagged += 1;
        }
        Err(Error::InvalidInput { .. }) => panic!("valid input rejected"),
        Err(_) => tally.errors += 1,
    }
}

#[test]
fn generic_scenes_are_reliable() {
    let mut r = rng(41);
    let (mut ok, mut reliable) = (0, 0);
    for _ in 0..300 {
        let s = default_scene(r.random());
        let obs = observe_noisy(&s, 0.5, &mut r);
        let Ok(res) = run(&s, &obs, &Options::default()) else { continue };
        ok += 1;
        if res.reliable {
            reliable += 1;
            assert!(res.warnings.is_empty());
        }
    }
    println!("generic scenes, sigma 0.5: {reliable} of {ok} solved results reliable");
    assert!(ok >= 280 && reliable * 100 >= ok * 95, "{reliable} of {ok} reliable");
}

#[test]
fn pure_rotation_is_flagged() {
    let mut r = rng(42);
    let mut t = Tally::default();
    for _ in 0..100 {
        let c = Vector3::new(0.0, 0.0, -4.0);
        let cams = [0, 1, 2].map(|_| {
            let target = Vector3::new(r.random_range(-0.4..0.4), r.random_range(-0.4..0.4), 0.0);
            camera_looking_at(focal(&mut r), pp(), c, target, r.random_range(-0.3..0.3))
        });
        let s = scene(cams, cloud(&mut r, 60));
        let obs = observe_noisy(&s, 0.5, &mut r);
        judge(run(&s, &obs, &Options::default()), |w| matches!(w, Warning::NoParallax { .. }), &mut t);
    }
    println!("pure rotation: {t:?}");
    assert!(t.flagged >= 20, "too few results reached the diagnostics: {t:?}");
}

#[test]
fn pure_translation_is_flagged() {
    let mut r = rng(43);
    let mut t = Tally::default();
    for _ in 0..100 {
        let rot = threeview::simulate::look_at(&Vector3::zeros(), &Vector3::z(), r.random_range(-0.3..0.3));
        let cams = [0, 1, 2].map(|_| {
            let c = Vector3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-5.0..-3.0));
            threeview::Camera { focal_length: focal(&mut r), principal_point: pp(), rotation: rot, translation: -(rot * c) }
        });
        let s = scene(cams, cloud(&mut r, 60));
        let obs = observe_noisy(&s, 0.5, &mut r);
        let flag = |w: &Warning| matches!(w, Warning::PureTranslation { .. } | Warning::FocalIllConditioned { .. });
        judge(run(&s, &obs, &Options::default()), flag, &mut t);
        let obs = observe(&s, 0.0, &mut r);
        judge(run(&s, &obs, &Options::default()), flag, &mut t);
    }
    println!("pure translation: {t:?}");
    assert!(t.flagged >= 10, "{t:?}");
}

#[test]
fn simultaneous_fixation_is_flagged() {
    let mut r = rng(44);
    let mut t = Tally::default();
    let p = RandomSceneParams { fixate: [true; 3], ..RandomSceneParams::default() };
    for _ in 0..100 {
        let s = random_scene(&mut r, &p);
        let obs = observe_noisy(&s, 0.5, &mut r);
        let flag = |w: &Warning| matches!(w, Warning::FocalIllConditioned { .. });
        judge(run(&s, &obs, &Options::default()), flag, &mut t);
        // Exact data: the Hessian itself is singular.
        let obs = observe(&s, 0.0, &mut r);
        judge(run(&s, &obs, &Options::default()), |w| matches!(w, Warning::FocalIllConditioned { .. }), &mut t);
    }
    println!("simultaneous fixation: {t:?}");
    assert!(t.flagged >= 50, "{t:?}");
}

#[test]
fn nearly_collinear_centres_are_flagged() {
    let mut r = rng(45);
    let mut t = Tally::default();
    for _ in 0..100 {
        let dir = Vector3::new(1.0, r.random_range(-0.2..0.2), 0.0).normalize();
        let off = Vector3::new(0.0, 0.0, 1.0) * r.random_range(-0.03..0.03);
        let base = Vector3::new(0.0, 0.0, -4.0);
        let centres = [base - dir, base + off, base + dir * r.random_range(1.5..2.5)];
        let cams = centres.map(|c| {
            let target = Vector3::new(r.random_range(-0.4..0.4), r.random_range(-0.4..0.4), 0.0);
            camera_looking_at(focal(&mut r), pp(), c, target, r.random_range(-0.3..0.3))
        });
        let s = scene(cams, cloud(&mut r, 60));
        let obs = observe_noisy(&s, 0.5, &mut r);
        judge(run(&s, &obs, &Options::default()), |w| matches!(w, Warning::CollinearCentres { .. }), &mut t);
    }
    println!("collinear centres: {t:?}");
    assert!(t.flagged >= 50, "{t:?}");
}

/// Two cameras fixating one point from equal distances (the paper's Fig. 5): the pair is
/// flagged as fixating and isosceles, its two-view solution is degenerate, and the three-view
/// solution, which the third camera determines (paper, end of Sec. 3), stays accurate.
#[test]
fn isosceles_fixating_pair_is_flagged() {
    let mut r = rng(46);
    for _ in 0..50 {
        let d = r.random_range(3.0..5.0);
        let a: f64 = r.random_range(0.3..0.6);
        let f = focal(&mut r);
        let c0 = Vector3::new(-a.sin(), 0.0, -a.cos()) * d;
        let c1 = Vector3::new(a.sin(), 0.0, -a.cos()) * d;
        let c2 = Vector3::new(r.random_range(-1.0..1.0), 1.5, -4.0);
        let target2 = Vector3::new(0.8, -0.8, 0.5);
        let cams = [
            camera_looking_at(f, pp(), c0, Vector3::zeros(), 0.1),
            camera_looking_at(f, pp(), c1, Vector3::zeros(), -0.1),
            camera_looking_at(focal(&mut r), pp(), c2, target2, 0.0),
        ];
        let s = scene(cams, cloud(&mut r, 60));
        let obs = observe(&s, 0.0, &mut r);
        let res = run(&s, &obs, &Options::default()).expect("three views determine an isosceles fixating pair");
        let p = &res.diagnostics.pairs[0];
        assert!(p.fixating() && p.isosceles_asymmetry < 1e-6, "pair 01 not flagged: {p:?}");
        let (ef, er, et) = max_errors(&res, &truth(&s));
        assert!(res.reliable && ef < 1e-6 && er < 1e-6 && et < 1e-6, "{ef:e} {er:e} {et:e} {:?}", res.warnings);
        let g = threeview::ImageGeometry::from_sizes([SIZE; 3]).unwrap();
        let m = threeview::PairMatches { points_i: &obs.m[0].0, points_j: &obs.m[0].1 };
        let tv = threeview::two_view(&obs.f[0], m, [pp(), pp()], g.f0, (0, 1));
        assert!(matches!(tv, Err(Error::DegenerateConfiguration { .. })), "two-view on the pair: {tv:?}");
    }
}

#[test]
fn pure_translation_with_known_focal_lengths_is_solved_and_not_flagged_for_them() {
    let mut r = rng(44);
    for _ in 0..50 {
        let rot = threeview::simulate::look_at(&Vector3::zeros(), &Vector3::z(), r.random_range(-0.3..0.3));
        let cams = [0, 1, 2].map(|_| {
            let c = Vector3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-5.0..-3.0));
            threeview::Camera { focal_length: focal(&mut r), principal_point: pp(), rotation: rot, translation: -(rot * c) }
        });
        let s = scene(cams, cloud(&mut r, 60));
        let obs = observe(&s, 0.0, &mut r);
        let known = threeview::FocalMode::Known(s.cameras.map(|c| c.focal_length));
        let res = run(&s, &obs, &Options { focal_mode: known, ..Options::default() }).expect("known focal lengths: only the motion");
        assert!(!res.warnings.iter().any(|w| matches!(w, Warning::PureTranslation { .. } | Warning::FocalIllConditioned { .. })));
        let (ef, er, et) = max_errors(&res, &truth(&s));
        assert!(ef < 1e-12 && er < 1e-7 && et < 1e-7, "{ef:e} {er:e} {et:e}");
    }
}
