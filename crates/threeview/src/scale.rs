//! The relative scale of the baselines from three-view tracks.
//!
//! The fundamental matrices fix the ratio |t2|/|t1| only through the triangle they close
//! (Eqs. 13-14): it is undetermined when a pair is left out (the robust initialiser drops an
//! inconsistent F) and ill-conditioned when the centres are nearly collinear. Points seen in all
//! three images fix it directly: triangulated from two views whose relative pose is trusted,
//! they must reproject onto their observations in the third view. The third camera keeps its
//! focal length and the direction of its centre from an anchor camera; the distance `s` along
//! that direction (`C_free = C_anchor + s d`) and, since an inconsistent F also tilts it, its
//! rotation are fitted.
//!
//! The fit: for each track the closed-form `s` of its cross-product residual
//! `x_obs x K R (X - C_anchor - s d) = 0`; their median starts Gauss-Newton on the reprojection
//! errors in (s, rotation).

use crate::error::{Error, Result};
use crate::views::Camera;
use crate::triangulation::triangulate;
use crate::geometry::rotation_exp;
use crate::lm;
use nalgebra::{Matrix2x4, Matrix3, Matrix4, Vector2, Vector3, Vector4, U4};

/// Tracks needed for a scale fit.
pub const MIN_SCALE_TRACKS: usize = 10;
const GAUSS_NEWTON_STEPS: usize = 20;

/// The fitted distance and how well the tracks agree with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScaleFit {
    /// New distance `|C_free - C_anchor|` before the result is renormalised to |C1 - C0| = 1.
    pub distance: f64,
    /// Previous distance, in the same units.
    pub previous_distance: f64,
    pub inliers: usize,
    /// RMS reprojection error of the inlier tracks in the free view, pixels.
    pub rms_px: f64,
}

/// The free camera's distance `s` along the baseline direction from the anchor and its
/// rotation increment `w` (`R = exp(w) R0`), fitted to the tracks' reprojection errors in the
/// free view: Gauss-Newton (every step taken, a damping of 1e-9 of the largest diagonal entry)
/// with a numeric 2 x 4 Jacobian, over the tracks within a threshold that starts at 3x the
/// median error (the distance and rotation from the decomposition can be off by many pixels)
/// and shrinks to `inlier_px`.
struct DistanceFit<'a> {
    /// Each track's point triangulated in the other two views and its observation in the free one.
    points: &'a [(Vector3<f64>, Vector2<f64>)],
    k: Matrix3<f64>,
    r: Matrix3<f64>,
    anchor: Vector3<f64>,
    direction: Vector3<f64>,
    inlier_px: f64,
}

impl DistanceFit<'_> {
    /// Each track's reprojection error in the free view (`None` behind the camera).
    #[inline]
    fn errors(&self, s: f64, w: &Vector3<f64>) -> Vec<Option<Vector2<f64>>> {
        let kr = self.k * rotation_exp(w) * self.r;
        let centre = self.anchor + self.direction * s;
        self.points
            .iter()
            .map(|(x, obs)| {
                let y = kr * (x - centre);
                (y.z > 0.0).then(|| Vector2::new(y.x / y.z - obs.x, y.y / y.z - obs.y))
            })
            .collect()
    }
}

fn median_error(e: &[Option<Vector2<f64>>]) -> f64 {
    let mut v: Vec<f64> = e.iter().flatten().map(|e| e.norm()).collect();
    let mid = v.len() / 2;
    if v.is_empty() { f64::INFINITY } else { *v.select_nth_unstable_by(mid, f64::total_cmp).1 }
}

impl lm::Problem<U4> for DistanceFit<'_> {
    type Params = (f64, Vector3<f64>);

    fn normal_equations(&self, &(s, w): &(f64, Vector3<f64>)) -> (Matrix4<f64>, Vector4<f64>) {
        let e0 = self.errors(s, &w);
        let threshold = (3.0 * median_error(&e0)).min(1e6).max(self.inlier_px);
        let h = [1e-7 * s.abs().max(1e-6), 1e-7, 1e-7, 1e-7];
        let perturbed: Vec<Vec<Option<Vector2<f64>>>> =
            (0..4).map(|p| if p == 0 { self.errors(s + h[0], &w) } else { self.errors(s, &(w + Vector3::ith(p - 1, h[p]))) }).collect();
        let mut jtj = Matrix4::zeros();
        let mut jte = Vector4::zeros();
        for (n, e) in e0.iter().enumerate() {
            let Some(e) = e.filter(|e| e.norm() <= threshold) else { continue };
            let mut jac = Matrix2x4::zeros();
            for p in 0..4 {
                let Some(ep) = perturbed[p][n] else { continue };
                jac.set_column(p, &((ep - e) / h[p]));
            }
            jtj += jac.transpose() * jac;
            jte += jac.transpose() * e;
        }
        (jtj, jte)
    }

    fn step(&self, &(s, w): &(f64, Vector3<f64>), delta: &Vector4<f64>) -> (f64, Vector3<f64>) {
        (s + delta[0], w + Vector3::new(delta[1], delta[2], delta[3]))
    }

    fn converged(&self, step: &lm::Accepted<'_, (f64, Vector3<f64>), U4>) -> bool {
        let s = step.params.0;
        step.delta[0].abs() <= 1e-12 * s.abs().max(1.0) && step.delta.fixed_rows::<3>(1).norm() <= 1e-12
    }
}

/// Refit the distance of camera `free` from camera `anchor` along their current baseline, and
/// the rotation of camera `free`, so that the three-view `tracks` (pixels in views 0, 1, 2) triangulated from the other two views
/// reproject in view `free`. Returns the cameras renormalised to camera 0 = world,
/// |C1 - C0| = 1, and the fit.
pub fn rescale_from_tracks(cameras: &[Camera; 3], free: usize, anchor: usize, tracks: &[[Vector2<f64>; 3]], inlier_px: f64) -> Result<([Camera; 3], ScaleFit)> {
    if free > 2 || anchor > 2 || free == anchor {
        return Err(Error::invalid("free, anchor", format!("must be two different views 0-2, got {free} and {anchor}")));
    }
    if !(inlier_px.is_finite() && inlier_px > 0.0) {
        return Err(Error::invalid("inlier_px", format!("must be positive, got {inlier_px}")));
    }
    if tracks.len() < MIN_SCALE_TRACKS {
        return Err(Error::TooFewMatches { pair: (free, anchor), got: tracks.len(), needed: MIN_SCALE_TRACKS });
    }
    let others: Vec<usize> = (0..3).filter(|&v| v != free).collect();
    let (ca, cf) = (cameras[anchor].centre(), cameras[free].centre());
    let previous_distance = (cf - ca).norm();
    if !(previous_distance > 0.0) {
        return Err(Error::degenerate(format!("camera {free} has no baseline to camera {anchor}: no direction to rescale along")));
    }
    let d = (cf - ca) / previous_distance;
    let projections = cameras.map(|c| c.projection());
    let points: Vec<(Vector3<f64>, Vector2<f64>)> = tracks
        .iter()
        .filter_map(|t| {
            let mut obs = [None; 3];
            for &v in &others {
                obs[v] = Some([t[v].x, t[v].y]);
            }
            triangulate(&projections, &obs).map(|x| (x, t[free]))
        })
        .filter(|(x, _)| x.iter().all(|v| v.is_finite()))
        .collect();
    let cam = cameras[free];
    let (k, r) = (cam.calibration(), cam.rotation);
    let kr = k * r;
    // x_obs x (a - s b) = 0 with a = K R (X - C_anchor), b = K R d.
    let b = kr * d;
    let mut seeds: Vec<f64> = points
        .iter()
        .filter_map(|(x, obs)| {
            let xo = Vector3::new(obs.x, obs.y, 1.0);
            let (ca_, cb) = (xo.cross(&(kr * (x - ca))), xo.cross(&b));
            let den = cb.norm_squared();
            (den > 0.0).then(|| ca_.dot(&cb) / den)
        })
        .filter(|s| s.is_finite())
        .collect();
    if seeds.len() < MIN_SCALE_TRACKS {
        return Err(Error::degenerate(format!("only {} tracks triangulate in views {others:?}", seeds.len())));
    }
    let mid = seeds.len() / 2;
    let start = *seeds.select_nth_unstable_by(mid, f64::total_cmp).1;
    let problem = DistanceFit { points: &points, k, r, anchor: ca, direction: d, inlier_px };
    let options = lm::Options { max_iterations: GAUSS_NEWTON_STEPS, method: lm::Method::GaussNewton { fraction: 1e-9 } };
    let (s, w) = lm::minimise(&problem, (start, Vector3::zeros()), &options).params;
    let inliers: Vec<f64> = problem.errors(s, &w).into_iter().flatten().map(|e| e.norm_squared()).filter(|e2| *e2 <= inlier_px * inlier_px).collect();
    if inliers.len() < MIN_SCALE_TRACKS || !(s > 0.0) || !s.is_finite() {
        return Err(Error::degenerate(format!(
            "the three-view tracks do not fix the distance of camera {free} from camera {anchor} ({} agree within {inlier_px} px, fitted distance {s:.3e})",
            inliers.len()
        )));
    }
    let rotation = rotation_exp(&w) * r;
    let with_distance = Camera { rotation, translation: -(rotation * (ca + d * s)), ..cam };
    let rms_px = (inliers.iter().sum::<f64>() / inliers.len() as f64).sqrt();
    let mut out = *cameras;
    out[free] = with_distance;
    Ok((normalise(&out)?, ScaleFit { distance: s, previous_distance, inliers: inliers.len(), rms_px }))
}

/// The same cameras in threeview's gauge: camera 0 the world frame, |C1 - C0| = 1.
fn normalise(cameras: &[Camera; 3]) -> Result<[Camera; 3]> {
    let (r0, c0) = (cameras[0].rotation, cameras[0].centre());
    let scale = (cameras[1].centre() - c0).norm();
    if !(scale > 0.0) {
        return Err(Error::degenerate("camera 1 has no baseline to camera 0 (pure rotation)"));
    }
    Ok(cameras.map(|c| {
        let rotation = c.rotation * r0.transpose();
        let centre = r0 * (c.centre() - c0) / scale;
        Camera { rotation, translation: -(rotation * centre), ..c }
    }))
}
