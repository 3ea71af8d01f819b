//! Synthetic scenes with known truth, for tests, benchmarks and the demo.
//!
//! Cameras and fundamental matrices use the boundary convention (pixels, `cam_from_world`
//! poses, `x_j^T F_ij x_i = 0`), so a scene exercises the whole public path.

use crate::geometry::cross_matrix;
use crate::views::{Camera, PAIRS};
use nalgebra::{Matrix3, Vector2, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;

/// A rigid scene seen by three cameras, with exact projections.
#[derive(Debug, Clone)]
pub struct Scene {
    pub cameras: [Camera; 3],
    pub image_size: (f64, f64),
    pub points: Vec<Vector3<f64>>,
}

/// Rotation `cam_from_world` of a camera at `centre` whose optical axis passes through
/// `target`, rolled by `roll` radians about that axis.
pub fn look_at(centre: &Vector3<f64>, target: &Vector3<f64>, roll: f64) -> Matrix3<f64> {
    let z = (target - centre).normalize();
    let helper = if z.y.abs() < 0.9 { Vector3::y() } else { Vector3::x() };
    let x0 = helper.cross(&z).normalize();
    let y0 = z.cross(&x0);
    let (s, c) = roll.sin_cos();
    let x = x0 * c + y0 * s;
    let y = z.cross(&x);
    Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}

/// A camera from its centre and the point it looks at.
pub fn camera_looking_at(f: f64, pp: Vector2<f64>, centre: Vector3<f64>, target: Vector3<f64>, roll: f64) -> Camera {
    let rotation = look_at(&centre, &target, roll);
    Camera { focal_length: f, principal_point: pp, rotation, translation: -(rotation * centre) }
}

impl Scene {
    /// `F_ij` with `x_j^T F_ij x_i = 0`, of unit Frobenius norm.
    pub fn fundamental(&self, i: usize, j: usize) -> Matrix3<f64> {
        let (a, b) = (&self.cameras[i], &self.cameras[j]);
        let r = b.rotation * a.rotation.transpose();
        let t = b.translation - r * a.translation;
        let ki = a.calibration().try_inverse().unwrap_or_else(Matrix3::identity);
        let kj = b.calibration().try_inverse().unwrap_or_else(Matrix3::identity);
        let f = kj.transpose() * cross_matrix(&t) * r * ki;
        f / f.norm()
    }

    /// The three fundamental matrices in the order of [`PAIRS`].
    pub fn fundamentals(&self) -> [Matrix3<f64>; 3] {
        PAIRS.map(|(i, j)| self.fundamental(i, j))
    }

    /// Pixel projection of a world point in camera `i`.
    pub fn project(&self, i: usize, x: &Vector3<f64>) -> [f64; 2] {
        let c = &self.cameras[i];
        let p = c.calibration() * (c.rotation * x + c.translation);
        [p.x / p.z, p.y / p.z]
    }

    /// Projections of all points in every image, each image point perturbed once by Gaussian
    /// noise of `sigma` px, so that two pairs sharing an image share its noisy points (the
    /// paper's Sec. 10 adds noise "to the x and y coordinates of each grid point").
    pub fn observe<R: Rng>(&self, sigma: f64, rng: &mut R) -> [Vec<[f64; 2]>; 3] {
        [0, 1, 2].map(|i| {
            self.points
                .iter()
                .map(|x| {
                    let p = self.project(i, x);
                    if sigma > 0.0 {
                        let dx: f64 = rng.sample(StandardNormal);
                        let dy: f64 = rng.sample(StandardNormal);
                        [p[0] + sigma * dx, p[1] + sigma * dy]
                    } else {
                        p
                    }
                })
                .collect()
        })
    }

    /// Distance (px) in image j of camera j's principal point from the epipolar line of camera
    /// i's principal point: 0 when the optical axes meet (a fixating pair, for which the
    /// two-view focal lengths are undetermined); small when they nearly do.
    pub fn fixation_distance_px(&self, i: usize, j: usize) -> f64 {
        let f = self.fundamental(i, j);
        let (pi, pj) = (self.cameras[i].principal_point, self.cameras[j].principal_point);
        let line = f * Vector3::new(pi.x, pi.y, 1.0);
        (line.x * pj.x + line.y * pj.y + line.z).abs() / line.x.hypot(line.y)
    }

    /// Bounding box `[min x, max x, min y, max y]` (px) of the points' projections in image `i`.
    pub fn footprint(&self, i: usize) -> [f64; 4] {
        self.points.iter().map(|x| self.project(i, x)).fold(
            [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY],
            |b, p| [b[0].min(p[0]), b[1].max(p[0]), b[2].min(p[1]), b[3].max(p[1])],
        )
    }

    /// Projections of all points in the images of a pair, with Gaussian noise of `sigma` px
    /// drawn afresh for this pair (for a pair alone; three-view trials use [`Scene::observe`]).
    pub fn matches<R: Rng>(&self, i: usize, j: usize, sigma: f64, rng: &mut R) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
        let mut noisy = |p: [f64; 2]| -> [f64; 2] {
            if sigma > 0.0 {
                let dx: f64 = rng.sample(StandardNormal);
                let dy: f64 = rng.sample(StandardNormal);
                [p[0] + sigma * dx, p[1] + sigma * dy]
            } else {
                p
            }
        };
        let mut a = Vec::with_capacity(self.points.len());
        let mut b = Vec::with_capacity(self.points.len());
        for x in &self.points {
            a.push(noisy(self.project(i, x)));
            b.push(noisy(self.project(j, x)));
        }
        (a, b)
    }
}

/// Parameters of [`random_scene`].
#[derive(Debug, Clone, Copy)]
pub struct RandomSceneParams {
    pub image_size: (f64, f64),
    /// Focal lengths are drawn uniformly in `[min, max]` times `max(w, h)`.
    pub focal_range: (f64, f64),
    pub n_points: usize,
    /// Largest angle (radians) between a camera's direction from the scene centre and the
    /// mean direction.
    pub spread: f64,
    /// Optical axes aim at the scene centre plus a random offset of this size (scene radius 1).
    pub aim_offset: f64,
    /// Cameras that aim exactly at the scene centre: two of them form a fixating pair, three a
    /// simultaneous fixation.
    pub fixate: [bool; 3],
}

impl Default for RandomSceneParams {
    fn default() -> Self {
        RandomSceneParams {
            image_size: (1024.0, 768.0),
            focal_range: (0.5, 2.0),
            n_points: 60,
            spread: 0.6,
            aim_offset: 0.35,
            fixate: [false; 3],
        }
    }
}

fn unit_in_cone<R: Rng>(rng: &mut R, axis: &Vector3<f64>, max_angle: f64) -> Vector3<f64> {
    loop {
        let v: Vector3<f64> =
            Vector3::new(rng.sample(StandardNormal), rng.sample(StandardNormal), rng.sample(StandardNormal));
        let n = v.norm();
        if n < 1e-9 {
            continue;
        }
        let v = v / n;
        let ang = v.dot(axis).clamp(-1.0, 1.0).acos();
        if ang <= max_angle {
            return v;
        }
        // Rejection is slow for narrow cones; draw by angle instead.
        let t = rng.random_range(0.0..max_angle);
        let perp = (v - axis * v.dot(axis)).normalize();
        if perp.iter().all(|c| c.is_finite()) {
            return axis * t.cos() + perp * t.sin();
        }
    }
}

/// Three cameras of different focal lengths around a random point cloud of radius 1.
pub fn random_scene<R: Rng>(rng: &mut R, p: &RandomSceneParams) -> Scene {
    let (w, h) = p.image_size;
    let pp = Vector2::new((w - 1.0) / 2.0, (h - 1.0) / 2.0);
    let size = w.max(h);
    let axis = Vector3::new(0.0, 0.0, -1.0);
    let cameras = [0, 1, 2].map(|i| {
        let f = size * rng.random_range(p.focal_range.0..=p.focal_range.1);
        let dist = rng.random_range(3.0..5.0) * (f / size).max(0.7);
        let centre = unit_in_cone(rng, &axis, p.spread) * dist;
        let offset: Vector3<f64> =
            Vector3::new(rng.sample(StandardNormal), rng.sample(StandardNormal), rng.sample(StandardNormal));
        let target = if p.fixate[i] { Vector3::zeros() } else { offset * (p.aim_offset / 3f64.sqrt()) };
        camera_looking_at(f, pp, centre, target, rng.random_range(-0.3..0.3))
    });
    let points = (0..p.n_points)
        .map(|_| {
            let v = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            v * 0.8
        })
        .collect();
    Scene { cameras, image_size: p.image_size, points }
}

/// The simulation of the paper (Sec. 10, Fig. 7): a curved grid surface seen by three
/// cameras, only the 0th and 2nd nearly fixating, the grid filling most of each 800 x 800 frame.
/// The paper gives the frame, the focal lengths and which pair nearly fixates, not its camera
/// positions; the defaults place cameras 0 and 2 left and right of the surface with optical
/// axes that almost meet (behind the surface, so that the grid stays central in both views), and
/// camera 1 above them looking at the centre of the surface, so that its axis passes far from
/// both others (`crates/threeview/tests/simulate.rs` checks all three).
#[derive(Debug, Clone, Copy)]
pub struct PaperSceneParams {
    /// Frame size (the paper: 800 x 800).
    pub image_size: (f64, f64),
    /// Focal lengths of the three cameras (the paper: 600 each).
    pub focal_lengths: [f64; 3],
    /// Grid points per side (the surface spans [-1, 1]^2 before bending).
    pub grid: usize,
    /// Depth of the bend: `z = curvature * x^2` (a cylinder-like surface).
    pub curvature: f64,
    /// Distance of the cameras from the centroid of the surface.
    pub distance: f64,
    /// Angle (radians) between the viewing directions of cameras 0 and 2 (about the y axis).
    pub baseline_angle: f64,
    /// Elevation (radians) of camera 1 above the plane of cameras 0 and 2.
    pub elevation: f64,
    /// How far behind the centroid (along z) the optical axes of cameras 0 and 2 meet.
    pub fixation_depth: f64,
    /// Camera 2 aims this far (along y) from the point camera 0 aims at: 0 = exact fixation
    /// of the pair 0-2; small = "nearly fixating".
    pub fixation_offset: f64,
    /// Offset (along y) of camera 1's aim from the centroid.
    pub camera1_aim_offset: f64,
}

impl Default for PaperSceneParams {
    fn default() -> Self {
        PaperSceneParams {
            image_size: (800.0, 800.0),
            focal_lengths: [600.0; 3],
            grid: 10,
            curvature: 0.5,
            distance: 2.0,
            baseline_angle: 0.9,
            elevation: 0.6,
            fixation_depth: 2.0,
            fixation_offset: 0.05,
            camera1_aim_offset: 0.0,
        }
    }
}

/// The scene of [`PaperSceneParams`].
pub fn paper_scene(p: &PaperSceneParams) -> Scene {
    let (w, h) = p.image_size;
    let pp = Vector2::new((w - 1.0) / 2.0, (h - 1.0) / 2.0);
    let n = p.grid.max(2);
    let mut points = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            let x = -1.0 + 2.0 * i as f64 / (n - 1) as f64;
            let y = -1.0 + 2.0 * j as f64 / (n - 1) as f64;
            points.push(Vector3::new(x, y, p.curvature * x * x));
        }
    }
    let centroid = Vector3::new(0.0, 0.0, points.iter().map(|q| q.z).sum::<f64>() / points.len() as f64);
    let half = p.baseline_angle / 2.0;
    let at = |azimuth: f64, elevation: f64| {
        centroid + Vector3::new(azimuth.sin() * elevation.cos(), -elevation.sin(), -azimuth.cos() * elevation.cos()) * p.distance
    };
    let fixation = centroid + Vector3::new(0.0, 0.0, p.fixation_depth);
    let cameras = [
        camera_looking_at(p.focal_lengths[0], pp, at(-half, 0.0), fixation, 0.0),
        camera_looking_at(p.focal_lengths[1], pp, at(0.0, p.elevation), centroid + Vector3::new(0.0, p.camera1_aim_offset, 0.0), 0.0),
        camera_looking_at(p.focal_lengths[2], pp, at(half, 0.0), fixation + Vector3::new(0.0, p.fixation_offset, 0.0), 0.0),
    ];
    Scene { cameras, image_size: p.image_size, points }
}
