//! The robust initialiser end to end: keypoints of three synthetic views with noise, pairwise
//! matches with outliers, robust F per pair, then `init::initialise`.

use crate::common::*;
use rand::rngs::StdRng;
use rand::Rng;
use rand_distr::StandardNormal;
use threeview::init::{initialise, Descriptors, InitInput, InitMode, InitOptions};
use threeview::ransac::{find_fundamental, RansacOptions};
use threeview::simulate::{random_scene, RandomSceneParams, Scene};
use threeview::reliability::Warning;
use threeview::{Error, FocalMode, ImageGeometry, PAIRS};

/// One image's keypoints (the scene's points with noise, then `extra` random clutter) and the
/// matches of each pair: every point seen by both, plus `outliers` random wrong pairs.
struct Images {
    keypoints: [Vec<[f64; 2]>; 3],
    descriptors: [Vec<f32>; 3],
    matches: [Vec<[usize; 2]>; 3],
}

const DIM: usize = 8;

fn images(scene: &Scene, sigma: f64, outlier_fraction: f64, r: &mut StdRng) -> Images {
    let n = scene.points.len();
    let (w, h) = scene.image_size;
    let extra = n / 2;
    // Descriptors: one random vector per scene point (plus noise per image), random for clutter.
    let point_desc: Vec<[f32; DIM]> = (0..n).map(|_| std::array::from_fn(|_| r.random_range(0.0..1.0))).collect();
    let mut keypoints: [Vec<[f64; 2]>; 3] = Default::default();
    let mut descriptors: [Vec<f32>; 3] = Default::default();
    for v in 0..3 {
        for (k, x) in scene.points.iter().enumerate() {
            let p = scene.project(v, x);
            let (dx, dy): (f64, f64) = (r.sample(StandardNormal), r.sample(StandardNormal));
            keypoints[v].push([p[0] + sigma * dx, p[1] + sigma * dy]);
            descriptors[v].extend(point_desc[k].iter().map(|d| d + 0.01 * r.random::<f32>()));
        }
        for _ in 0..extra {
            keypoints[v].push([r.random_range(0.0..w), r.random_range(0.0..h)]);
            descriptors[v].extend((0..DIM).map(|_| r.random_range(0.0..1.0f32)));
        }
    }
    let matches = PAIRS.map(|_| {
        let mut m: Vec<[usize; 2]> = (0..n).map(|k| [k, k]).collect();
        let wrong = (outlier_fraction * n as f64) as usize;
        for _ in 0..wrong {
            m.push([r.random_range(0..n + extra), r.random_range(0..n + extra)]);
        }
        m
    });
    Images { keypoints, descriptors, matches }
}

struct Robust {
    f: [nalgebra::Matrix3<f64>; 3],
    inliers: [Vec<[usize; 2]>; 3],
}

fn robust_f(im: &Images) -> Robust {
    let mut f = [nalgebra::Matrix3::zeros(); 3];
    let mut inliers: [Vec<[usize; 2]>; 3] = Default::default();
    for (k, &(i, j)) in PAIRS.iter().enumerate() {
        let a: Vec<[f64; 2]> = im.matches[k].iter().map(|m| im.keypoints[i][m[0]]).collect();
        let b: Vec<[f64; 2]> = im.matches[k].iter().map(|m| im.keypoints[j][m[1]]).collect();
        let res = find_fundamental(&a, &b, &RansacOptions::default()).expect("robust F");
        f[k] = res.f;
        inliers[k] = im.matches[k].iter().zip(&res.inliers).filter(|(_, &ok)| ok).map(|(m, _)| *m).collect();
    }
    Robust { f, inliers }
}

fn input<'a>(scene: &Scene, im: &'a Images, rf: &'a Robust, descriptors: bool) -> InitInput<'a> {
    InitInput {
        fundamentals: [&rf.f[0], &rf.f[1], &rf.f[2]],
        keypoints: [&im.keypoints[0], &im.keypoints[1], &im.keypoints[2]],
        inlier_matches: [&rf.inliers[0], &rf.inliers[1], &rf.inliers[2]],
        matches: Some([&im.matches[0], &im.matches[1], &im.matches[2]]),
        descriptors: descriptors.then(|| [0, 1, 2].map(|v| Descriptors { data: &im.descriptors[v], dim: DIM })),
        geometry: ImageGeometry::from_sizes([scene.image_size; 3]).expect("sizes"),
        focal_mode: FocalMode::Free,
        focal_prior: None,
    }
}

/// A generic scene of 300 points; focal lengths 0.6-1.2 x the image size, as of most cameras.
fn scene(seed: u64) -> Scene {
    random_scene(&mut rng(seed), &RandomSceneParams { n_points: 300, focal_range: (0.6, 1.2), ..RandomSceneParams::default() })
}

#[test]
fn recovers_cameras_from_matches_with_outliers() {
    let (mut reliable, mut errors) = (0, Vec::new());
    for seed in 0..8 {
        let s = scene(100 + seed);
        let mut r = rng(200 + seed);
        let im = images(&s, 0.5, 0.3, &mut r);
        let rf = robust_f(&im);
        let init = initialise(&input(&s, &im, &rf, true), &InitOptions::default()).expect("initialise");
        let (f_err, r_err, _) = max_errors(&init.cameras, &truth(&s));
        // The chosen candidate is a refinement, with its inliers, and the outliers are not kept.
        let chosen = &init.candidates[init.chosen.expect("robust mode chooses")];
        let kept = chosen.inlier_matches.as_ref().expect("a refinement");
        let wrong = kept.iter().flatten().filter(|m| m[0] != m[1]).count();
        assert!(wrong * 100 <= kept.iter().map(Vec::len).sum::<usize>(), "{wrong} wrong matches kept");
        let three = init.reconstruction.tracks.keypoints.iter().filter(|t| t.iter().all(Option::is_some)).count();
        assert!(three >= 270, "{three} of 300 points seen in all three views");
        println!("seed {seed}: focal error {:.3} %, rotation error {:.4} deg, reliable {}: {:?}", 100.0 * f_err, r_err.to_degrees(), init.verdict.reliable, init.verdict.reasons);
        errors.push(f_err);
        assert!(r_err.to_degrees() < 0.5, "seed {seed}: rotation error {} deg", r_err.to_degrees());
        // A reliable verdict promises focal lengths determined to the verdict's focal_std (5 %).
        if init.verdict.reliable {
            reliable += 1;
            assert!(f_err < init_focal_std() && r_err.to_degrees() < 1.0, "seed {seed} is called reliable with focal error {f_err}");
        }
    }
    // At 0.5 px the jointly refined focal lengths of such scenes are 0.1-1.2 % off even when
    // the refinement starts from the true cameras.
    errors.sort_by(f64::total_cmp);
    assert!(errors[3] < 0.01 && errors[7] < 0.025 && reliable >= 5, "focal errors {errors:?}, {reliable} of 8 reliable");
}

fn init_focal_std() -> f64 {
    InitOptions::default().verdict.focal_std
}

#[test]
fn transfer_matching_completes_tracks_that_the_matcher_missed() {
    let s = scene(7);
    let mut r = rng(8);
    let mut im = images(&s, 0.3, 0.0, &mut r);
    // The odd points are matched in pair 0-1 only: half of the three-view tracks are missing.
    im.matches[1].retain(|m| m[0] % 2 == 0);
    im.matches[2].retain(|m| m[0] % 2 == 0);
    let rf = robust_f(&im);
    let init = initialise(&input(&s, &im, &rf, true), &InitOptions::default()).expect("initialise");
    let chosen = &init.candidates[init.chosen.expect("chosen")];
    assert!(chosen.label.ends_with("with transfer tracks"), "{}", chosen.label);
    let added: usize = chosen.inlier_matches.as_ref().expect("inliers")[1].iter().filter(|m| m[0] % 2 == 1).count();
    // Each of the 150 odd points is predicted in image 2 from its match in pair 0-1.
    assert!(added > 120, "only {added} matches of pair 0-2 restored");
    for k in [1, 2] {
        assert!(chosen.inlier_matches.as_ref().expect("inliers")[k].iter().all(|m| m[0] == m[1]), "a wrong match was added");
    }
}

#[test]
fn paper_mode_is_the_decomposition() {
    let s = scene(11);
    let mut r = rng(12);
    let im = images(&s, 0.0, 0.0, &mut r);
    let rf = robust_f(&im);
    let opts = InitOptions { mode: InitMode::Paper, ..InitOptions::default() };
    let init = initialise(&input(&s, &im, &rf, false), &opts).expect("paper");
    assert!(init.candidates.is_empty() && init.chosen.is_none());
    let (f_err, _, _) = max_errors(&init.cameras, &truth(&s));
    assert!(f_err < 1e-6, "{f_err}");
}

#[test]
fn bad_input_is_a_typed_error() {
    let s = scene(13);
    let mut r = rng(14);
    let im = images(&s, 0.5, 0.0, &mut r);
    let rf = robust_f(&im);
    let mut bad = im.matches.clone();
    bad[2].push([0, 1_000_000]);
    let mut inp = input(&s, &im, &rf, true);
    inp.matches = Some([&bad[0], &bad[1], &bad[2]]);
    assert!(matches!(initialise(&inp, &InitOptions::default()), Err(Error::InvalidInput { argument, .. }) if argument == "matches12"));
    let short = vec![0.0f32; 3];
    let mut inp = input(&s, &im, &rf, true);
    inp.descriptors = Some([Descriptors { data: &short, dim: DIM }; 3]);
    assert!(matches!(initialise(&inp, &InitOptions::default()), Err(Error::InvalidInput { argument, .. }) if argument == "descriptors0"));
    let opts = InitOptions { inlier_px: f64::NAN, ..InitOptions::default() };
    assert!(matches!(initialise(&input(&s, &im, &rf, true), &opts), Err(Error::InvalidInput { .. })));
    let mut inp = input(&s, &im, &rf, true);
    inp.focal_prior = Some([1000.0, f64::INFINITY, 1000.0]);
    assert!(matches!(initialise(&inp, &InitOptions::default()), Err(Error::InvalidInput { argument, .. }) if argument == "focal_prior"));
}

/// Nearly collinear centres (camera 1 0.02-0.04 off the line of cameras 0 and 2, smallest
/// triangle angle about 1-2 deg), each camera looking near the origin at 300 points.
fn collinear_scene(seed: u64) -> Scene {
    use nalgebra::{Vector2, Vector3};
    use threeview::simulate::camera_looking_at;
    let mut r = rng(seed);
    let size = (1024.0, 768.0);
    let pp = Vector2::new((size.0 - 1.0) / 2.0, (size.1 - 1.0) / 2.0);
    let dir = Vector3::new(1.0, r.random_range(-0.2..0.2), 0.0).normalize();
    let off = Vector3::new(0.0, 0.0, r.random_range(0.02..0.04));
    let base = Vector3::new(0.0, 0.0, -4.0);
    let centres = [base - dir, base + off, base + dir * r.random_range(1.5..2.5)];
    let cameras = centres.map(|c| {
        let target = Vector3::new(r.random_range(-0.3..0.3), r.random_range(-0.3..0.3), 0.0);
        camera_looking_at(1024.0 * r.random_range(0.6..1.2), pp, c, target, r.random_range(-0.3..0.3))
    });
    let points = (0..300).map(|_| Vector3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0))).collect();
    Scene { cameras, image_size: size, points }
}

fn says_collinear(reasons: &[String]) -> bool {
    reasons.iter().any(|w| w.contains("collinear"))
}

/// Collinear centres leave the baseline ratio undetermined by the three F's (the decomposition
/// warns), but the three-view tracks the joint refinement fits determine it: the verdict no
/// longer gives that warning as a reason (it did before), and the ratio is right.
#[test]
fn collinear_centres_are_no_reason_when_the_tracks_fix_the_ratio() {
    let (mut warned, mut reliable) = (0, 0);
    for seed in 0..6 {
        let s = collinear_scene(300 + seed);
        let im = images(&s, 0.5, 0.1, &mut rng(400 + seed));
        let rf = robust_f(&im);
        let init = initialise(&input(&s, &im, &rf, false), &InitOptions::default()).expect("initialise");
        let (f_err, r_err, c_err) = max_errors(&init.cameras, &truth(&s));
        println!("seed {seed}: focal {f_err:.4}, rotation {:.3} deg, centres {c_err:.4}, {:?}", r_err.to_degrees(), init.verdict.reasons);
        if !init.cameras.warnings.iter().any(|w| matches!(w, Warning::CollinearCentres { .. })) {
            continue;
        }
        warned += 1;
        reliable += usize::from(init.verdict.reliable);
        assert!(!says_collinear(&init.verdict.reasons), "seed {seed}: {:?}", init.verdict.reasons);
        assert!(f_err < 0.05 && r_err.to_degrees() < 0.5 && c_err < 0.02, "seed {seed}: focal {f_err}, centres {c_err}");
    }
    assert!(warned >= 4 && reliable >= 2, "{warned} scenes warned collinear, {reliable} reliable");
}

/// The same scenes with no point seen in all three views (each pair matches its own third of
/// the points): nothing fixes the ratio, camera 2's distance is wrong, and the warning stays.
#[test]
fn collinear_centres_without_three_view_tracks_stay_flagged() {
    let mut wrong = 0;
    for seed in 0..6 {
        let s = collinear_scene(300 + seed);
        let mut im = images(&s, 0.5, 0.0, &mut rng(400 + seed));
        for (k, m) in im.matches.iter_mut().enumerate() {
            m.retain(|x| x[0] % 3 == k);
        }
        let rf = robust_f(&im);
        let Ok(init) = initialise(&input(&s, &im, &rf, false), &InitOptions::default()) else { continue };
        let (f_err, r_err, c_err) = max_errors(&init.cameras, &truth(&s));
        println!("seed {seed}: focal {f_err:.4}, rotation {:.3} deg, centres {c_err:.4}, {:?}", r_err.to_degrees(), init.verdict.reasons);
        assert!(!init.verdict.reliable, "seed {seed}");
        if init.cameras.warnings.iter().any(|w| matches!(w, Warning::CollinearCentres { .. })) {
            assert!(says_collinear(&init.verdict.reasons), "seed {seed}: {:?}", init.verdict.reasons);
        }
        wrong += usize::from(c_err > 0.05);
    }
    assert!(wrong >= 4, "only {wrong} of 6 scenes without tracks are wrong: the test shows nothing");
}
