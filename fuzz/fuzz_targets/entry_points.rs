//! Arbitrary bytes as matrices, points, sizes and options for every public entry point. A
//! crash is a panic or a success output with NaN/Inf (or a non-positive focal length).
#![no_main]

use libfuzzer_sys::fuzz_target;
use nalgebra::{Matrix3, Vector2, Vector3};
use rand::SeedableRng;
use threeview::refine::{refine_on_matches, EpipolarOptions, FocalFit, FocalPrior};
use threeview::init::{initialise, Descriptors, InitInput, InitMode, InitOptions};
use threeview::points::{correct_and_triangulate, reconstruct_points, Observation, PointOptions};
use threeview::ransac::{find_fundamental, RansacOptions, RealFocalCheck};
use threeview::simulate::{random_scene, RandomSceneParams};
use threeview::{decompose, Camera, FocalMode, ImageGeometry, Options, PairMatches, SignRule, PAIRS};

/// Reads numbers from the input: a tag byte chooses a raw f64 (any bit pattern: NaN, Inf,
/// subnormals, huge) or a small value on a pixel-like scale; past the end everything is 0.
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn byte(&mut self) -> u8 {
        let (b, rest) = self.0.split_first().map_or((0, &[][..]), |(b, r)| (*b, r));
        self.0 = rest;
        b
    }
    fn f64(&mut self) -> f64 {
        match self.byte() {
            0..=31 => f64::from_le_bytes(std::array::from_fn(|_| self.byte())),
            tag => (i16::from_le_bytes([self.byte(), self.byte()]) as f64) * (tag as f64 / 4096.0),
        }
    }
    fn points(&mut self, n: usize) -> Vec<[f64; 2]> {
        (0..n).map(|_| [self.f64(), self.f64()]).collect()
    }
    fn matrix(&mut self) -> Matrix3<f64> {
        Matrix3::from_fn(|_, _| self.f64())
    }
}

fn finite(v: impl IntoIterator<Item = f64>) -> bool {
    v.into_iter().all(f64::is_finite)
}

fn check_camera(c: &Camera) {
    assert!(c.focal_length.is_finite() && c.focal_length > 0.0, "focal length {}", c.focal_length);
    assert!(finite(c.rotation.iter().chain(c.translation.iter()).copied()), "non-finite pose {c:?}");
}

fn options(b: &mut Bytes<'_>) -> Options {
    let mut o = Options::default();
    let flags = b.byte();
    o.focal_mode = [FocalMode::Free, FocalMode::EqualMinimise, FocalMode::EqualProject][(flags % 3) as usize];
    o.motion.sign_rule = if flags & 4 == 0 { SignRule::Cheirality } else { SignRule::Paper };
    o.motion.accelerate = flags & 8 == 0;
    o.focal.multi_start = flags & 16 == 0;
    o
}

fn run_decompose(f: [Matrix3<f64>; 3], m: &[(Vec<[f64; 2]>, Vec<[f64; 2]>)], g: &ImageGeometry, o: &Options) {
    let pm = |k: usize| PairMatches { points_i: &m[k].0, points_j: &m[k].1 };
    if let Ok(res) = decompose([&f[0], &f[1], &f[2]], [pm(0), pm(1), pm(2)], g, o) {
        res.cameras.iter().for_each(check_camera);
        let d = &res.diagnostics;
        assert!(finite([d.min_centre_angle_deg, d.focal.cost]));
        assert!(d.pairs.iter().all(|p| finite([p.axis_coplanarity, p.isosceles_asymmetry, p.rotation_deg, p.epipolar_rms_px])));
        assert_eq!(res.reliable, res.warnings.is_empty());
    }
}

fn geometry(b: &mut Bytes<'_>) -> Option<ImageGeometry> {
    if b.byte() % 2 == 0 {
        ImageGeometry::from_sizes([0, 1, 2].map(|_| (b.f64(), b.f64()))).ok()
    } else {
        Some(ImageGeometry { principal_points: [0, 1, 2].map(|_| Vector2::new(b.f64(), b.f64())), f0: b.f64() })
    }
}

/// Cameras from fuzzed rotation vectors (orthonormal, so they pass validation) or raw matrices.
fn cameras(b: &mut Bytes<'_>) -> [Camera; 3] {
    [0, 1, 2].map(|_| {
        let raw = b.byte() % 4 == 0;
        let rotation = if raw { b.matrix() } else { threeview::geometry::rotation_exp(&Vector3::new(b.f64(), b.f64(), b.f64())) };
        Camera {
            focal_length: b.f64(),
            principal_point: Vector2::new(b.f64(), b.f64()),
            rotation,
            translation: Vector3::new(b.f64(), b.f64(), b.f64()),
        }
    })
}

fn check_points(points: &[threeview::points::Point]) {
    for p in points.iter().filter(|p| p.converged) {
        assert!(finite(p.xyz.iter().copied()) && p.error_px.is_finite(), "converged point with NaN: {p:?}");
    }
}

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    match b.byte() % 11 {
        0 => {
            // decompose on arbitrary matrices and points
            let f = [b.matrix(), b.matrix(), b.matrix()];
            let m: Vec<_> = (0..3).map(|_| {
                let n = (b.byte() % 24) as usize;
                (b.points(n), b.points(n))
            }).collect();
            let o = options(&mut b);
            if let Some(g) = geometry(&mut b) {
                run_decompose(f, &m, &g, &o);
            }
        }
        1 | 2 => {
            // decompose on a real scene with fuzzed corruptions and noise
            let mut rng = rand::rngs::StdRng::seed_from_u64(u64::from(b.byte()));
            let fixate = b.byte();
            let p = RandomSceneParams { n_points: 8 + (b.byte() % 40) as usize, fixate: [fixate & 1 != 0, fixate & 2 != 0, fixate & 4 != 0], ..Default::default() };
            let scene = random_scene(&mut rng, &p);
            let sigma = (b.byte() as f64) / 32.0;
            let mut m: Vec<_> = PAIRS.iter().map(|&(i, j)| scene.matches(i, j, sigma, &mut rng)).collect();
            let mut f = scene.fundamentals();
            for _ in 0..(b.byte() % 6) {
                let what = b.byte();
                let k = (what % 3) as usize;
                match what / 3 % 4 {
                    0 => f[k][((what / 12) % 9) as usize] = b.f64(),
                    1 => {
                        let idx = b.byte() as usize;
                        let len = m[k].0.len();
                        if len > 0 {
                            m[k].0[idx % len] = [b.f64(), b.f64()];
                        }
                    }
                    2 => {
                        let keep = b.byte() as usize;
                        m[k].0.truncate(keep);
                        m[k].1.truncate(keep);
                    }
                    _ => f[k] *= b.f64(),
                }
            }
            let o = options(&mut b);
            let g = ImageGeometry::from_sizes([scene.image_size; 3]).ok();
            if let Some(g) = g {
                run_decompose(f, &m, &g, &o);
            }
        }
        3 => {
            // two-view entry points
            let f = b.matrix();
            let n = (b.byte() % 24) as usize;
            let (pi, pj) = (b.points(n), b.points(n));
            let pp = [Vector2::new(b.f64(), b.f64()), Vector2::new(b.f64(), b.f64())];
            let f0 = b.f64();
            if let Ok(fl) = threeview::two_view_focal_lengths(&f, &pp[0], &pp[1], f0) {
                assert!(finite(fl) && fl.iter().all(|&v| v > 0.0), "{fl:?}");
            }
            if let Ok(tv) = threeview::two_view(&f, PairMatches { points_i: &pi, points_j: &pj }, pp, f0, (0, 1)) {
                assert!(finite(tv.focal_lengths) && tv.focal_lengths.iter().all(|&v| v > 0.0));
                assert!(finite(tv.rotation.iter().chain(tv.translation.iter()).copied()));
            }
        }
        4 => {
            // fundamental matrices from matches: 8-point, EFNS, LO-RANSAC
            let n = (b.byte() % 40) as usize;
            // Sometimes one point too many in image j: the lengths must agree.
            let extra = usize::from(b.byte() % 8 == 0);
            let pi = b.points(n);
            let pj = &b.points(n + extra)[..];
            if let Ok(f) = threeview::fundamental::eight_point(&pi, pj) {
                assert!(finite(f.iter().copied()));
            }
            if let Ok(r) = threeview::fundamental::optimal_fundamental(&pi, pj, &Default::default()) {
                assert!(finite(r.f.iter().copied()) && r.rms_px.is_finite(), "{r:?}");
            }
            let start = nalgebra::Matrix3::from_fn(|_, _| b.f64());
            let jacobians: Vec<[[f64; 2]; 2]> = (0..pi.len()).map(|_| [[b.f64(), b.f64()], [b.f64(), b.f64()]]).collect();
            let weighted = b.byte() % 2 == 0 && pj.len() == pi.len();
            if let Ok(f) = threeview::fundamental::sampson_fundamental(&pi, pj, &start, weighted.then_some((&jacobians[..], &jacobians[..]))) {
                assert!(finite(f.iter().copied()), "{f:?}");
            }
            let lens = threeview::distortion::DivisionOptions { grid: 3 + (b.byte() % 4) as usize, ..Default::default() };
            let views = [threeview::PairMatches { points_i: &pi, points_j: pj }];
            if let Ok(e) = threeview::distortion::estimate_division(&views, [b.f64(), b.f64()], b.f64(), &lens) {
                assert!(e.model.lambda.is_finite() && !e.lambda_std.is_nan(), "{e:?}");
            }
            let check = (b.byte() % 2 == 0).then(|| RealFocalCheck { principal_points: [Vector2::new(b.f64(), b.f64()), Vector2::new(b.f64(), b.f64())], f0: b.f64() });
            let opts = RansacOptions { threshold: b.f64(), confidence: b.f64(), max_iterations: (b.byte() as usize) * 4, seed: 0, real_focal_check: check, refine: b.byte() % 2 == 0 };
            if let Ok(r) = find_fundamental(&pi, pj, &opts) {
                assert!(finite(r.f.iter().copied()) && r.mean_sampson_px.is_finite() && r.inliers.len() == pi.len());
            }
        }
        5 => {
            // correction and triangulation of arbitrary observations
            let cams = cameras(&mut b);
            let obs: Vec<Observation> = (0..(b.byte() % 16)).map(|_| {
                let mask = b.byte();
                [0, 1, 2].map(|v| (mask >> v & 1 == 1).then(|| [b.f64(), b.f64()]))
            }).collect();
            let opts = PointOptions { parallel: false, ..Default::default() };
            if let Ok(points) = correct_and_triangulate(&cams, &obs, &opts) {
                assert_eq!(points.len(), obs.len());
                check_points(&points);
            }
        }
        8 => {
            // joint refinement on matches and tracks: a scene's cameras (one focal length
            // disturbed) or arbitrary ones, with corrupted matches and tracks
            let mut rng = rand::rngs::StdRng::seed_from_u64(u64::from(b.byte()));
            let p = RandomSceneParams { n_points: 8 + (b.byte() % 40) as usize, ..Default::default() };
            let scene = random_scene(&mut rng, &p);
            let sigma = (b.byte() as f64) / 32.0;
            let mut m: Vec<_> = PAIRS.iter().map(|&(i, j)| scene.matches(i, j, sigma, &mut rng)).collect();
            let cams = if b.byte() % 2 == 0 {
                cameras(&mut b)
            } else {
                let mut c = scene.cameras;
                c[1].focal_length *= 1.0 + b.f64() * 0.01;
                c
            };
            for _ in 0..(b.byte() % 4) {
                let k = (b.byte() % 3) as usize;
                let idx = b.byte() as usize;
                let len = m[k].1.len();
                if len > 0 {
                    m[k].1[idx % len] = [b.f64(), b.f64()];
                }
            }
            let mut tracks: Vec<[[f64; 2]; 3]> =
                scene.points.iter().take((b.byte() % 50) as usize).map(|x| [0, 1, 2].map(|v| scene.project(v, x))).collect();
            if !tracks.is_empty() && b.byte() % 2 == 0 {
                let k = b.byte() as usize % tracks.len();
                tracks[k][(b.byte() % 3) as usize] = [b.f64(), b.f64()];
            }
            let opts = EpipolarOptions {
                focal: [FocalFit::Free, FocalFit::Shared, FocalFit::Held][(b.byte() % 3) as usize],
                loss_scale_px: b.f64(),
                inlier_px: b.f64(),
                reselections: (b.byte() % 3) as usize,
                max_iterations: (b.byte() % 20) as usize,
                focal_prior: (b.byte() % 2 == 0).then(|| FocalPrior { focal: [b.f64(), b.f64(), b.f64()], log_sigma: b.f64() }),
            };
            let views = [0, 1, 2].map(|k| PairMatches { points_i: &m[k].0, points_j: &m[k].1 });
            if let Ok(fit) = refine_on_matches(&cams, &views, None, &tracks, &opts) {
                fit.cameras.iter().for_each(check_camera);
                assert!(fit.rms_px.is_finite() && fit.rms_start_px.is_finite(), "{fit:?}");
                assert!(fit.focal_std.iter().all(|s| !s.is_nan() && *s >= 0.0), "{fit:?}");
                assert!(!fit.cost.is_nan() && fit.cost >= 0.0, "{fit:?}");
                assert!(fit.inliers.iter().zip(&m).all(|(f, mm)| f.len() == mm.0.len()));
            }
        }
        9 => {
            // the robust initialiser on a real scene's keypoints and index matches, corrupted
            let mut rng = rand::rngs::StdRng::seed_from_u64(u64::from(b.byte()));
            let p = RandomSceneParams { n_points: 10 + (b.byte() % 40) as usize, ..Default::default() };
            let scene = random_scene(&mut rng, &p);
            let sigma = (b.byte() as f64) / 64.0;
            let n = scene.points.len();
            let mut kp: Vec<Vec<[f64; 2]>> = (0..3).map(|v| scene.matches(v, v, sigma, &mut rng).0).collect();
            let mut m: Vec<Vec<[usize; 2]>> = (0..3).map(|_| (0..n).map(|k| [k, k]).collect()).collect();
            let mut f = scene.fundamentals();
            let mut desc: Vec<Vec<f32>> = (0..3).map(|_| (0..n * 4).map(|k| (k % 7) as f32).collect()).collect();
            for _ in 0..(b.byte() % 6) {
                let what = b.byte();
                let k = (what % 3) as usize;
                let idx = b.byte() as usize;
                match what / 3 % 5 {
                    0 => f[k][idx % 9] = b.f64(),
                    1 => kp[k][idx % n] = [b.f64(), b.f64()],
                    2 => {
                        let len = m[k].len();
                        if len > 0 {
                            m[k][idx % len] = [b.byte() as usize % (n + 2), b.byte() as usize % (n + 2)];
                        }
                    }
                    3 => desc[k][idx % (n * 4)] = b.f64() as f32,
                    _ => m[k].truncate(idx % (n + 1)),
                }
            }
            let flags = b.byte();
            let focal_mode = match flags % 4 {
                0 => FocalMode::Free,
                1 => FocalMode::EqualProject,
                2 => FocalMode::Known([b.f64(), b.f64(), b.f64()]),
                _ => FocalMode::Known([scene.cameras[0].focal_length; 3]),
            };
            let opts = InitOptions {
                mode: if flags & 4 == 0 { InitMode::Robust } else { InitMode::Paper },
                inlier_px: if flags & 8 == 0 { 1.0 } else { b.f64() },
                refine: flags & 16 == 0,
                ..InitOptions::default()
            };
            let Some(geometry) = geometry(&mut b) else { return };
            let input = InitInput {
                fundamentals: [&f[0], &f[1], &f[2]],
                keypoints: [&kp[0], &kp[1], &kp[2]],
                inlier_matches: [&m[0], &m[1], &m[2]],
                matches: None,
                descriptors: (flags & 32 == 0).then(|| [0, 1, 2].map(|v| Descriptors { data: &desc[v], dim: 4 })),
                geometry,
                focal_mode,
                focal_prior: (flags & 64 != 0).then(|| [b.f64(), b.f64(), b.f64()]),
            };
            if let Ok(init) = initialise(&input, &opts) {
                init.cameras.cameras.iter().for_each(check_camera);
                assert_eq!(init.verdict.reliable, init.verdict.reasons.is_empty());
                assert!(init.chosen.is_none_or(|k| k < init.candidates.len()));
                assert!(init.candidates.iter().all(|c| !c.score.is_nan() && c.cost.is_none_or(|v| !v.is_nan())));
                check_points(&init.reconstruction.points);
            }
        }
        10 => {
            // descriptor matching on arbitrary values (or bytes, as SIFT's, which take the
            // integer search where the CPU has it), shapes and ratios
            let dim = (b.byte() % 9) as usize;
            let as_bytes = b.byte() % 2 == 0;
            let rows = |b: &mut Bytes<'_>| -> Vec<f32> {
                let n = (b.byte() % 40) as usize * dim.max(1) + (b.byte() % 3 == 0) as usize;
                (0..n).map(|_| if as_bytes { b.byte() as f32 } else { b.f64() as f32 }).collect()
            };
            let (da, db) = (rows(&mut b), rows(&mut b));
            if let Ok(m) = threeview::matching::mutual_ratio_matches(&da, &db, dim, b.f64() as f32) {
                assert!(m.windows(2).all(|w| w[0][0] < w[1][0]), "rows matched twice or unsorted: {m:?}");
                assert!(m.iter().all(|p| p[0] < da.len() / dim && p[1] < db.len() / dim));
                let mut columns: Vec<usize> = m.iter().map(|p| p[1]).collect();
                columns.sort_unstable();
                columns.dedup();
                assert_eq!(columns.len(), m.len(), "a column matched twice: {m:?}");
            }
        }
        _ => {
            // tracks and the points pipeline from keypoints and index matches
            let cams = cameras(&mut b);
            let kp: Vec<Vec<[f64; 2]>> = (0..3).map(|_| { let n = (b.byte() % 12) as usize; b.points(n) }).collect();
            let m: Vec<Vec<[usize; 2]>> = (0..3).map(|_| (0..(b.byte() % 12)).map(|_| [(b.byte() % 14) as usize, (b.byte() % 14) as usize]).collect()).collect();
            let opts = PointOptions { parallel: false, ..Default::default() };
            if let Ok(rec) = reconstruct_points(&cams, [&kp[0], &kp[1], &kp[2]], [&m[0], &m[1], &m[2]], &opts) {
                rec.cameras.iter().for_each(|c| assert!(finite(c.rotation.iter().chain(c.translation.iter()).copied())));
                check_points(&rec.points);
            }
        }
    }
});
