//! 3-D points from the cameras and the pairwise matches (paper Secs. 8-9): tracks, optimal
//! correction (three-view or two-view), triangulation, mirror resolution.

use crate::correction::{correct_three_view, correct_two_view};
use crate::error::{Error, Result};
use crate::frame::{check_pixel, paper_point, pixel_from_paper};
use crate::geometry::cross_matrix;
use crate::views::{Camera, PAIRS};
use crate::tracks::{link, Source, Tracks};
use crate::triangulation::{is_mirrored, mirror_cameras, project, triangulate};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// One reconstructed point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// Position in the world frame of the cameras (camera 0's frame for `decompose` output).
    pub xyz: Vector3<f64>,
    /// Corrected pixel positions in the views that see the point.
    pub corrected: [Option<[f64; 2]>; 3],
    /// RMS over the point's views of |observed - corrected| = the reprojection error of `xyz`.
    pub error_px: f64,
    /// RMS reprojection error of the linear triangulation of the uncorrected observations
    /// (NaN unless [`PointOptions::uncorrected_error`] is set).
    pub error_uncorrected_px: f64,
    pub source: Source,
    /// The correction converged (false on the trifocal plane or for non-finite data).
    pub converged: bool,
}

/// Observations of one point: pixel positions per view, `None` where not seen.
pub type Observation = [Option<[f64; 2]>; 3];

/// Corrects and triangulates a batch of observations (each seen in two or three views).
pub fn correct_and_triangulate(cameras: &[Camera; 3], observations: &[Observation], opts: &PointOptions) -> Result<Vec<Point>> {
    check_cameras(cameras)?;
    for (i, o) in observations.iter().enumerate() {
        let views = o.iter().filter(|v| v.is_some()).count();
        if views < 2 {
            return Err(Error::invalid("observations", format!("point {i} is seen in {views} view(s), at least 2 are needed")));
        }
        if let Some(problem) = o.iter().flatten().find_map(|p| check_pixel(p).err()) {
            return Err(Error::invalid("observations", format!("point {i}: a view {problem}")));
        }
    }
    let frame = Frame::new(cameras);
    let run = |o: &Observation| frame.point(o, opts.uncorrected_error);
    Ok(if opts.parallel { observations.par_iter().map(run).collect() } else { observations.iter().map(run).collect() })
}

fn check_cameras(cameras: &[Camera; 3]) -> Result<()> {
    for (i, c) in cameras.iter().enumerate() {
        let finite = c.rotation.iter().chain(c.translation.iter()).chain(c.principal_point.iter()).all(|v| v.is_finite());
        if !(finite && c.focal_length.is_finite() && c.focal_length > 0.0) {
            return Err(Error::invalid(format!("cameras[{i}]"), "needs a positive focal length and finite pose"));
        }
        if (c.rotation * c.rotation.transpose() - Matrix3::identity()).amax() > 1e-6 {
            return Err(Error::invalid(format!("cameras[{i}]"), "rotation is not orthonormal"));
        }
    }
    Ok(())
}

/// The common normalised frame of the correction: `x = ((u-cx)/s, (v-cy)/s, 1)` in every
/// image with one scale `s`, so that the corrected distance is in pixels.
struct Frame {
    cameras: [Camera; 3],
    projections: [nalgebra::Matrix3x4<f64>; 3],
    scale: f64,
    /// `(x_i, G_ij x_j) = 0` for the pairs (0,1), (0,2), (1,2).
    g: [Matrix3<f64>; 3],
}

impl Frame {
    fn new(cameras: &[Camera; 3]) -> Self {
        let scale = cameras.iter().map(|c| c.focal_length).sum::<f64>() / 3.0;
        let g = PAIRS.map(|(i, j)| {
            let (a, b) = (&cameras[i], &cameras[j]);
            let r = b.rotation * a.rotation.transpose();
            let t = b.translation - r * a.translation;
            // x_j^T F x_i = 0 in pixels, then the paper's (x_i, G x_j) = 0 in the frame.
            let ki = a.calibration().try_inverse().unwrap_or_else(Matrix3::zeros);
            let kj = b.calibration().try_inverse().unwrap_or_else(Matrix3::zeros);
            let f = kj.transpose() * cross_matrix(&t) * r * ki;
            let g = pixel_from_paper(&a.principal_point, scale).transpose()
                * f.transpose()
                * pixel_from_paper(&b.principal_point, scale);
            let n = g.norm();
            if n > 0.0 {
                g / n
            } else {
                g
            }
        });
        Frame { cameras: *cameras, projections: cameras.map(|c| c.projection()), scale, g }
    }

    fn to_pixel(&self, i: usize, x: &Vector3<f64>) -> [f64; 2] {
        let pp = self.cameras[i].principal_point;
        [pp.x + self.scale * x.x / x.z, pp.y + self.scale * x.y / x.z]
    }

    fn point(&self, o: &Observation, uncorrected_error: bool) -> Point {
        let v: [Option<Vector3<f64>>; 3] =
            [0, 1, 2].map(|i| o[i].map(|p| paper_point(&p, &self.cameras[i].principal_point, self.scale)));
        let (corrected, converged, source) = match v {
            [Some(a), Some(b), Some(c)] => {
                let r = correct_three_view(&self.g, &[a, b, c]);
                ([0, 1, 2].map(|i| Some(self.to_pixel(i, &r.x[i]))), r.converged, Source::ThreeView)
            }
            _ => {
                let k = match v {
                    [Some(_), Some(_), None] => 0,
                    [Some(_), None, Some(_)] => 1,
                    _ => 2,
                };
                let (i, j) = PAIRS[k];
                let (a, b) = (v[i].unwrap_or_default(), v[j].unwrap_or_default());
                let r = correct_two_view(&self.g[k], &[a, b]);
                let mut c = [None; 3];
                c[i] = Some(self.to_pixel(i, &r.x[0]));
                c[j] = Some(self.to_pixel(j, &r.x[1]));
                (c, r.converged, Source::Pair(k))
            }
        };
        // Reprojection error of the linear triangulation of the raw observations.
        let raw_rms = |x: Option<Vector3<f64>>| -> f64 {
            let Some(x) = x else { return f64::NAN };
            let (mut s, mut n) = (0.0, 0.0);
            for (i, p) in o.iter().enumerate() {
                if let Some(p) = p {
                    let q = project(&self.cameras[i], &x);
                    s += (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                    n += 1.0;
                }
            }
            (s / n).sqrt()
        };
        let xyz = triangulate(&self.projections, &corrected);
        let error_uncorrected_px =
            if uncorrected_error { raw_rms(triangulate(&self.projections, o)) } else { f64::NAN };
        // The corrected pixels are the projections of xyz (to ~1e-11 px, tested), so the
        // correction length is its reprojection error without projecting again.
        let error_px = if xyz.is_some() { correction_rms(o, &corrected) } else { f64::NAN };
        Point {
            xyz: xyz.unwrap_or_else(|| Vector3::repeat(f64::NAN)),
            corrected,
            error_px,
            error_uncorrected_px,
            source,
            // An overflowing error is no success (observations are bounded by MAX_PIXEL, so
            // this only guards the invariant that converged points are finite).
            converged: converged && xyz.is_some() && error_px.is_finite(),
        }
    }
}

/// RMS over the views of |observed - corrected|.
fn correction_rms(o: &Observation, corrected: &[Option<[f64; 2]>; 3]) -> f64 {
    let (mut s, mut n) = (0.0, 0.0);
    for (p, c) in o.iter().zip(corrected) {
        if let (Some(p), Some(c)) = (p, c) {
            s += (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2);
            n += 1.0;
        }
    }
    (s / n).sqrt()
}

/// Options of [`correct_and_triangulate`] and [`reconstruct_points`].
#[derive(Debug, Clone, Copy)]
pub struct PointOptions {
    /// Spread the points over rayon's threads.
    pub parallel: bool,
    /// Apply Eq. (28) (with the camera flip it needs) when most points are behind camera 0
    /// ([`reconstruct_points`] only).
    pub resolve_mirror: bool,
    /// Also triangulate the uncorrected observations and report their reprojection error
    /// (about 20 % more time).
    pub uncorrected_error: bool,
}

impl Default for PointOptions {
    fn default() -> Self {
        PointOptions { parallel: true, resolve_mirror: true, uncorrected_error: true }
    }
}

/// Points of a three-view reconstruction with the cameras they are consistent with.
#[derive(Debug, Clone)]
pub struct Reconstruction {
    pub cameras: [Camera; 3],
    pub points: Vec<Point>,
    pub tracks: Tracks,
    /// Eq. (28) flipped the reconstruction.
    pub mirrored: bool,
}

/// The tracks of pairwise matches and their observations (pixels): linked once when several
/// reconstructions under different cameras share the matches (the initialiser's candidates).
#[derive(Debug, Clone)]
pub struct LinkedTracks {
    tracks: Tracks,
    observations: Vec<Observation>,
}

impl LinkedTracks {
    /// Tracks from the pairwise matches (index pairs into `keypoints`).
    pub fn new(keypoints: [&[[f64; 2]]; 3], matches: [&[[usize; 2]]; 3]) -> Result<Self> {
        for (i, k) in keypoints.iter().enumerate() {
            crate::frame::check_points(k, &format!("keypoints{i}"))?;
        }
        let tracks = link([keypoints[0].len(), keypoints[1].len(), keypoints[2].len()], matches)?;
        let observations = tracks.keypoints.iter().map(|kp| [0, 1, 2].map(|i| kp[i].map(|k| keypoints[i][k]))).collect();
        Ok(LinkedTracks { tracks, observations })
    }
}

/// Tracks from the pairwise matches (index pairs into `keypoints`), then correction and
/// triangulation of every track; points that failed are kept with `converged = false`.
pub fn reconstruct_points(
    cameras: &[Camera; 3],
    keypoints: [&[[f64; 2]]; 3],
    matches: [&[[usize; 2]]; 3],
    opts: &PointOptions,
) -> Result<Reconstruction> {
    let LinkedTracks { tracks, observations } = LinkedTracks::new(keypoints, matches)?;
    reconstruct_tracks(cameras, tracks, &observations, opts)
}

/// [`reconstruct_points`] of tracks already linked.
pub fn reconstruct_linked(cameras: &[Camera; 3], linked: &LinkedTracks, opts: &PointOptions) -> Result<Reconstruction> {
    reconstruct_tracks(cameras, linked.tracks.clone(), &linked.observations, opts)
}

fn reconstruct_tracks(cameras: &[Camera; 3], tracks: Tracks, observations: &[Observation], opts: &PointOptions) -> Result<Reconstruction> {
    let mut points = correct_and_triangulate(cameras, observations, opts)?;
    let mut cams = *cameras;
    let mut mirrored = false;
    if opts.resolve_mirror {
        let seen0: Vec<Vector3<f64>> =
            points.iter().filter(|p| p.converged && p.corrected[0].is_some()).map(|p| p.xyz).collect();
        if is_mirrored(&cameras[0], &seen0) {
            mirrored = true;
            cams = mirror_cameras(cameras);
            for p in &mut points {
                p.xyz = -p.xyz;
            }
        }
    }
    Ok(Reconstruction { cameras: cams, points, tracks, mirrored })
}
