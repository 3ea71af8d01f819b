//! Secs. 8-9: optimal correction, triangulation, tracks, mirror.

use crate::common::*;
use nalgebra::Vector3;
use rand::Rng;
use threeview::points::{correct_and_triangulate, reconstruct_points, Observation, PointOptions};
use threeview::tracks::{link, Source};
use threeview::triangulation::{is_mirrored, mirror_cameras, project};
use threeview::{Camera, Options, PAIRS};

/// Cameras from the exact decomposition and the true points in the output frame.
fn exact_setup(seed: u64) -> ([Camera; 3], Vec<Vector3<f64>>, threeview::simulate::Scene) {
    let scene = default_scene(seed);
    let obs = observe(&scene, 0.0, &mut rng(seed));
    let res = run(&scene, &obs, &Options::default()).unwrap();
    let c0 = &scene.cameras[0];
    let d = (scene.cameras[1].centre() - c0.centre()).norm();
    let pts = scene.points.iter().map(|x| c0.rotation * (x - c0.centre()) / d).collect();
    (res.cameras, pts, scene)
}

fn observations(scene: &threeview::simulate::Scene, sigma: f64, r: &mut rand::rngs::StdRng) -> Vec<Observation> {
    use rand_distr::StandardNormal;
    scene
        .points
        .iter()
        .enumerate()
        .map(|(k, x)| {
            let mut o: Observation = [0, 1, 2].map(|i| {
                let p = scene.project(i, x);
                let (a, b): (f64, f64) = (r.sample(StandardNormal), r.sample(StandardNormal));
                Some([p[0] + sigma * a, p[1] + sigma * b])
            });
            if k % 4 != 0 {
                o[k % 4 - 1] = None; // three quarters are pair-only points, one per pair
            }
            o
        })
        .collect()
}

#[test]
fn exact_points_are_unchanged_and_triangulated_exactly() {
    for seed in 0..50 {
        let (cams, truth_pts, scene) = exact_setup(seed);
        let obs = observations(&scene, 0.0, &mut rng(seed));
        let pts = correct_and_triangulate(&cams, &obs, &PointOptions { parallel: false, ..PointOptions::default() }).unwrap();
        for ((p, o), x) in pts.iter().zip(&obs).zip(&truth_pts) {
            assert!(p.converged);
            for (&seen, &corrected) in o.iter().zip(&p.corrected) {
                if let (Some(a), Some(b)) = (seen, corrected) {
                    assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9, "moved {a:?} -> {b:?}");
                }
            }
            assert!(p.error_px < 1e-9, "exact point has error {}", p.error_px);
            assert!((p.xyz - x).norm() < 1e-9 * x.norm().max(1.0), "{} vs {}", p.xyz, x);
        }
    }
}

#[test]
fn noisy_corrections_satisfy_every_epipolar_equation() {
    let mut r = rng(41);
    let mut worst = 0.0f64;
    for seed in 0..30 {
        let (cams, _, scene) = exact_setup(seed);
        let obs = observations(&scene, 1.0, &mut r);
        let pts = correct_and_triangulate(&cams, &obs, &PointOptions::default()).unwrap();
        for (p, o) in pts.iter().zip(&obs) {
            assert!(p.converged, "not converged: {p:?} {o:?}");
            // Each corrected pixel is the projection of the triangulated point: all epipolar
            // equations hold and the rays meet.
            for (cam, corrected) in cams.iter().zip(&p.corrected) {
                if let Some(c) = corrected {
                    let q = project(cam, &p.xyz);
                    worst = worst.max((c[0] - q[0]).abs().max((c[1] - q[1]).abs()));
                }
            }
            assert!(p.error_px <= p.error_uncorrected_px * (1.0 + 1e-9) + 1e-9, "{} > {}", p.error_px, p.error_uncorrected_px);
        }
    }
    println!("largest |corrected - projection of triangulated point|: {worst:.2e} px");
    assert!(worst < 1e-8);
}

#[test]
fn optimal_correction_reaches_the_minimum_reprojection_error() {
    // The constrained minimum equals min over X of the reprojection error: polish X by
    // Gauss-Newton on the pixel residuals and check that it cannot do better.
    let mut r = rng(42);
    let (cams, _, scene) = exact_setup(3);
    let obs = observations(&scene, 1.0, &mut r);
    let pts = correct_and_triangulate(&cams, &obs, &PointOptions { parallel: false, ..PointOptions::default() }).unwrap();
    for (p, o) in pts.iter().zip(&obs) {
        let cost = |x: &Vector3<f64>| -> f64 {
            (0..3).filter_map(|i| o[i].map(|m| (m, project(&cams[i], x)))).map(|(m, q)| (m[0] - q[0]).powi(2) + (m[1] - q[1]).powi(2)).sum()
        };
        let mut x = p.xyz;
        for _ in 0..20 {
            let h = 1e-7 * (1.0 + x.norm());
            let grad = Vector3::from_fn(|k, _| {
                let mut a = x;
                let mut b = x;
                a[k] += h;
                b[k] -= h;
                (cost(&a) - cost(&b)) / (2.0 * h)
            });
            let hess = nalgebra::Matrix3::from_fn(|k, l| {
                let mut pp = x;
                pp[k] += h;
                pp[l] += h;
                let mut pm = x;
                pm[k] += h;
                pm[l] -= h;
                let mut mp = x;
                mp[k] -= h;
                mp[l] += h;
                let mut mm = x;
                mm[k] -= h;
                mm[l] -= h;
                (cost(&pp) - cost(&pm) - cost(&mp) + cost(&mm)) / (4.0 * h * h)
            });
            let Some(step) = hess.cholesky().map(|c| c.solve(&grad)) else { break };
            if cost(&(x - step)) < cost(&x) {
                x -= step;
            } else {
                break;
            }
        }
        let views = o.iter().filter(|v| v.is_some()).count() as f64;
        let polished = (cost(&x) / views).sqrt();
        assert!(p.error_px <= polished * (1.0 + 1e-6) + 1e-9, "correction {} vs polished optimum {}", p.error_px, polished);
    }
}

#[test]
fn tracks_link_pairs_and_drop_inconsistent_components() {
    // 0: a three-view point matched 0-1, 1-2 only; 1: pair 02 only; 2: inconsistent (keypoint
    // 2 of image 0 matched to keypoints 2 and 3 of image 1 through image 2).
    let m01: &[[usize; 2]] = &[[0, 0], [2, 2]];
    let m02: &[[usize; 2]] = &[[1, 1], [2, 2], [1, 1]];
    let m12: &[[usize; 2]] = &[[0, 0], [3, 2]];
    let t = link([3, 4, 3], [m01, m02, m12]).unwrap();
    assert_eq!(t.keypoints, vec![[Some(0), Some(0), Some(0)], [Some(1), None, Some(1)]]);
    assert_eq!(t.source, vec![Source::ThreeView, Source::Pair(1)]);
    assert_eq!((t.inconsistent, t.duplicates), (1, 1));
    assert!(matches!(link([3, 4, 3], [&[[3, 0]], m02, m12]), Err(threeview::Error::InvalidInput { .. })));
}

#[test]
fn tracks_are_the_consistent_connected_components_of_random_matches() {
    // Dense random matches among few keypoints: chains, repeats and conflicts. The reference
    // is a flood fill over the match graph, component by component.
    let mut r = rng(91);
    for trial in 0..50 {
        let n = [r.random_range(1..30), r.random_range(1..30), r.random_range(1..30)];
        let lists: [Vec<[usize; 2]>; 3] =
            PAIRS.map(|(i, j)| (0..r.random_range(0..40)).map(|_| [r.random_range(0..n[i]), r.random_range(0..n[j])]).collect());
        let t = link(n, [&lists[0][..], &lists[1][..], &lists[2][..]]).unwrap();
        let offset = [0, n[0], n[0] + n[1]];
        let mut neighbours = vec![Vec::new(); n.iter().sum()];
        let mut distinct = std::collections::BTreeSet::new();
        for (k, &(i, j)) in PAIRS.iter().enumerate() {
            for m in &lists[k] {
                neighbours[offset[i] + m[0]].push(offset[j] + m[1]);
                neighbours[offset[j] + m[1]].push(offset[i] + m[0]);
                distinct.insert((k, *m));
            }
        }
        let (mut seen, mut expected, mut inconsistent) = (vec![false; neighbours.len()], Vec::new(), 0);
        for start in (0..neighbours.len()).filter(|&v| !neighbours[v].is_empty()) {
            if seen[start] {
                continue;
            }
            let (mut stack, mut nodes) = (vec![start], Vec::new());
            seen[start] = true;
            while let Some(v) = stack.pop() {
                nodes.push(v);
                for &w in &neighbours[v] {
                    if !seen[w] {
                        seen[w] = true;
                        stack.push(w);
                    }
                }
            }
            let mut kp = [None; 3];
            let image = |v: usize| (0..3).rev().find(|&i| v >= offset[i]).unwrap();
            if nodes.iter().all(|&v| kp[image(v)].replace(v - offset[image(v)]).is_none()) {
                expected.push(kp);
            } else {
                inconsistent += 1;
            }
        }
        let mut got = t.keypoints.clone();
        got.sort();
        expected.sort();
        assert_eq!(got, expected, "trial {trial}");
        assert_eq!(t.inconsistent, inconsistent, "trial {trial}");
        assert_eq!(t.duplicates, lists.iter().map(Vec::len).sum::<usize>() - distinct.len(), "trial {trial}");
        for (kp, source) in t.keypoints.iter().zip(&t.source) {
            let seen_in: Vec<usize> = (0..3).filter(|&v| kp[v].is_some()).collect();
            let want = if seen_in.len() == 3 { Source::ThreeView } else { Source::Pair(PAIRS.iter().position(|&(i, j)| seen_in == [i, j]).unwrap()) };
            assert_eq!(*source, want, "trial {trial}");
        }
    }
}

#[test]
fn mirror_flips_points_and_camera_centres_together() {
    let (cams, truth_pts, scene) = exact_setup(5);
    let mirrored = mirror_cameras(&cams);
    let flipped: Vec<Vector3<f64>> = truth_pts.iter().map(|x| -x).collect();
    for (x, y) in truth_pts.iter().zip(&flipped) {
        for i in 0..3 {
            let (a, b) = (project(&cams[i], x), project(&mirrored[i], y));
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        }
    }
    assert!(!is_mirrored(&cams[0], &truth_pts) && is_mirrored(&cams[0], &flipped));
    // The pipeline leaves a correct reconstruction alone and repairs a mirrored one.
    let kp: Vec<Vec<[f64; 2]>> = (0..3).map(|i| scene.points.iter().map(|x| scene.project(i, x)).collect()).collect();
    let ids: Vec<[usize; 2]> = (0..scene.points.len()).map(|k| [k, k]).collect();
    let rec = reconstruct_points(&cams, [&kp[0], &kp[1], &kp[2]], [&ids, &ids, &ids], &PointOptions::default()).unwrap();
    assert!(!rec.mirrored && rec.points.iter().all(|p| p.source == Source::ThreeView));
    let rec = reconstruct_points(&mirrored, [&kp[0], &kp[1], &kp[2]], [&ids, &ids, &ids], &PointOptions::default()).unwrap();
    assert!(rec.mirrored);
    for (p, x) in rec.points.iter().zip(&truth_pts) {
        assert!((p.xyz - x).norm() < 1e-8);
    }
}
