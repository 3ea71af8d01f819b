//! The public entry points in pixels: three-view cameras from three fundamental matrices
//! (Secs. 2-7) and the two-view baseline, with OpenCV's conventions at the boundary (see
//! `docs/conventions.md` and [`crate::frame`]), and their options and results. The types they
//! share with the other stages are in [`crate::views`].
//!
//! Output pose convention: `cam_from_world` as pycolmap uses it (`X_cam = R X_world + t`),
//! camera 0 is the world frame, and the scale is fixed by `|C1 - C0| = 1`.

use crate::error::{Error, Result};
use crate::focal::{known as known_focal, minimise_equal, minimise_free, project_equal, FocalCost, FocalOptions};
use crate::frame::{check_pixel, check_points, paper_fundamental, paper_point, points_in_range};
use crate::motion::{solve_motion, MotionOptions, PairPoints};
use crate::reliability::{min_triangle_angle, pair_diagnostics, warnings, Diagnostics, Warning};
use crate::twoview::MIN_SIGN_MATCHES;
use crate::twoview::{bougnoux_x, pair_motion};
use crate::views::{Camera, PairMatches, PAIRS};
use nalgebra::{Matrix3, Vector2, Vector3};

/// Principal points and the scaling constant f0 of Eq. (1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageGeometry {
    pub principal_points: [Vector2<f64>; 3],
    pub f0: f64,
}

impl ImageGeometry {
    /// Principal points at the image centres `((w-1)/2, (h-1)/2)` (pixel centres at integers),
    /// `f0` the mean over the images of `max(w, h)`.
    pub fn from_sizes(sizes: [(f64, f64); 3]) -> Result<Self> {
        for (i, &(w, h)) in sizes.iter().enumerate() {
            if !(w.is_finite() && h.is_finite() && w >= 2.0 && h >= 2.0) {
                return Err(Error::invalid(format!("image_size[{i}]"), format!("({w}, {h}) is not a valid image size")));
            }
        }
        Ok(ImageGeometry {
            principal_points: sizes.map(|(w, h)| Vector2::new((w - 1.0) / 2.0, (h - 1.0) / 2.0)),
            f0: sizes.iter().map(|&(w, h)| w.max(h)).sum::<f64>() / 3.0,
        })
    }

    fn validate(&self) -> Result<()> {
        if !(self.f0.is_finite() && self.f0 > 0.0) {
            return Err(Error::invalid("f0", format!("{} is not a positive finite number", self.f0)));
        }
        for (i, pp) in self.principal_points.iter().enumerate() {
            check_pixel(&[pp.x, pp.y]).map_err(|problem| Error::invalid(format!("principal_points[{i}]"), problem))?;
        }
        Ok(())
    }
}

/// How the focal lengths are constrained (Sec. 3).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum FocalMode {
    /// Three independent focal lengths minimising Eq. (5).
    #[default]
    Free,
    /// One focal length minimising Eq. (7).
    EqualMinimise,
    /// The free solution projected onto equal focal lengths by Eq. (8).
    EqualProject,
    /// Focal lengths known in advance (pixels): only the motion is computed.
    Known([f64; 3]),
}

#[derive(Debug, Clone, Copy)]
pub struct Options {
    pub focal_mode: FocalMode,
    pub focal: FocalOptions,
    pub motion: MotionOptions,
    /// Weights of the pair terms (01, 02, 12) of Eqs. (5) and (7); the paper's are all 1.
    pub pair_weights: [f64; 3],
}

impl Default for Options {
    fn default() -> Self {
        Options { focal_mode: FocalMode::default(), focal: FocalOptions::default(), motion: MotionOptions::default(), pair_weights: [1.0; 3] }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ThreeViewCameras {
    pub cameras: [Camera; 3],
    pub diagnostics: Diagnostics,
    /// No [`Warning`] applies: the configuration determines the cameras.
    pub reliable: bool,
    /// The reasons not to trust the result (empty when `reliable`).
    pub warnings: Vec<Warning>,
}

/// Converts matches to paper vectors with the given per-image scales (f0 or the focal lengths).
fn paper_points(m: &PairMatches<'_>, pps: [&Vector2<f64>; 2], scales: [f64; 2]) -> [Vec<Vector3<f64>>; 2] {
    [
        m.points_i.iter().map(|p| paper_point(p, pps[0], scales[0])).collect(),
        m.points_j.iter().map(|p| paper_point(p, pps[1], scales[1])).collect(),
    ]
}

fn check_matches(m: &PairMatches<'_>, pair: (usize, usize)) -> Result<()> {
    let name = || format!("matches{}{}", pair.0, pair.1);
    if m.points_i.len() != m.points_j.len() {
        return Err(Error::invalid(
            name(),
            format!("has {} points in image {} but {} in image {}", m.points_i.len(), pair.0, m.points_j.len(), pair.1),
        ));
    }
    // The name is formatted only for a bad point (the check runs on every decomposition).
    if !(points_in_range(m.points_i) && points_in_range(m.points_j)) {
        check_points(m.points_i, &name())?;
        check_points(m.points_j, &name())?;
    }
    // The sign tests need them; checked here so that no work is done first.
    if m.points_i.len() < MIN_SIGN_MATCHES {
        return Err(Error::TooFewMatches { pair, got: m.points_i.len(), needed: MIN_SIGN_MATCHES });
    }
    Ok(())
}

/// Cameras of three views from the fundamental matrices of the pairs (0,1), (0,2), (1,2)
/// (OpenCV convention `x_j^T F_ij x_i = 0`) and each pair's own matches (used only for the
/// sign tests; no three-view matches are needed).
pub fn decompose(
    fundamentals: [&Matrix3<f64>; 3],
    matches: [PairMatches<'_>; 3],
    geometry: &ImageGeometry,
    opts: &Options,
) -> Result<ThreeViewCameras> {
    geometry.validate()?;
    let pp = &geometry.principal_points;
    let f0 = geometry.f0;
    let mut fp = [Matrix3::zeros(); 3];
    for (k, &(i, j)) in PAIRS.iter().enumerate() {
        fp[k] = paper_fundamental(fundamentals[k], &pp[i], &pp[j], f0, ["F01", "F02", "F12"][k])?;
        check_matches(&matches[k], (i, j))?;
    }
    let cost = FocalCost::new(&fp[0], &fp[1], &fp[2]).weighted(opts.pair_weights)?;
    let focal = match opts.focal_mode {
        FocalMode::Free => minimise_free(&cost, &opts.focal)?,
        FocalMode::EqualMinimise => minimise_equal(&cost)?,
        FocalMode::EqualProject => project_equal(&cost, &minimise_free(&cost, &opts.focal)?)?,
        FocalMode::Known(f) => known_focal(&cost, &(Vector3::from(f) / f0))?,
    };
    let fr = focal.focal_over_f0; // f / f0
    // Eq. (9): E_ij = diag(1,1,f0/f_i) F_ij diag(1,1,f0/f_j).
    let e = [0, 1, 2].map(|k| {
        let (i, j) = PAIRS[k];
        Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 1.0 / fr[i]))
            * fp[k]
            * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 1.0 / fr[j]))
    });
    let focal_px = fr * f0;
    let pts = [0, 1, 2].map(|k| {
        let (i, j) = PAIRS[k];
        paper_points(&matches[k], [&pp[i], &pp[j]], [focal_px[i], focal_px[j]])
    });
    let pair_points = [0, 1, 2].map(|k| PairPoints { xi: &pts[k][0], xj: &pts[k][1] });
    let motion = solve_motion(e, pair_points, &opts.motion)?;
    let scale = motion.t1.norm();
    if !(scale > 1e-12) {
        return Err(Error::degenerate("camera 1 has no baseline to camera 0 (pure rotation)"));
    }
    let centres = [Vector3::zeros(), motion.t1 / scale, motion.t2 / scale];
    let axes = [Matrix3::identity(), motion.r1, motion.r2];
    let cameras = [0, 1, 2].map(|i| Camera {
        focal_length: focal_px[i],
        principal_point: pp[i],
        rotation: axes[i].transpose(),
        translation: -(axes[i].transpose() * centres[i]),
    });
    let min_centre_angle_deg = min_triangle_angle(&centres).to_degrees();
    let pairs = [0, 1, 2].map(|k| {
        let (i, j) = PAIRS[k];
        pair_diagnostics(&cameras[i], &cameras[j], fundamentals[k], &matches[k])
    });
    let diagnostics = Diagnostics { f0, focal, motion, min_centre_angle_deg, pairs };
    let warnings = warnings(&diagnostics, matches!(opts.focal_mode, FocalMode::Known(_)));
    Ok(ThreeViewCameras { cameras, diagnostics, reliable: warnings.is_empty(), warnings })
}

/// The two-view baseline of one pair (i, j).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoViewCameras {
    /// Focal lengths of cameras i and j (pixels).
    pub focal_lengths: [f64; 2],
    /// Pose of camera j relative to camera i (`X_j = R X_i + t`), `|t| = 1`.
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
    /// Agreement of the matches on the sign of Eq. (12).
    pub sign_margin: f64,
    /// Fraction of matches in front of both cameras.
    pub in_front: f64,
}

/// Both focal lengths of a pair from its F alone (Bougnoux's closed form), in pixels.
pub fn two_view_focal_lengths(f: &Matrix3<f64>, pp_i: &Vector2<f64>, pp_j: &Vector2<f64>, f0: f64) -> Result<[f64; 2]> {
    if !(f0.is_finite() && f0 > 0.0) {
        return Err(Error::invalid("f0", format!("{f0} is not a positive finite number")));
    }
    let fp = paper_fundamental(f, pp_i, pp_j, f0, "F")?;
    let (xi, eta) = bougnoux_x(&fp)?;
    for (cam, x) in [(0, xi), (1, eta)] {
        if !(x > -1.0) {
            return Err(Error::ImaginaryFocalLength { camera: cam, x });
        }
    }
    Ok([f0 / (1.0 + xi).sqrt(), f0 / (1.0 + eta).sqrt()])
}

/// Two-view self-calibration and relative pose of one pair (the paper's "2view" method).
/// `cameras` names the two images in errors (`ImaginaryFocalLength::camera` is `cameras.0` or
/// `cameras.1`).
pub fn two_view(
    f: &Matrix3<f64>,
    matches: PairMatches<'_>,
    pp: [Vector2<f64>; 2],
    f0: f64,
    cameras: (usize, usize),
) -> Result<TwoViewCameras> {
    check_matches(&matches, cameras)?;
    for (k, p) in pp.iter().enumerate() {
        check_pixel(&[p.x, p.y]).map_err(|problem| Error::invalid(format!("principal_points[{k}]"), problem))?;
    }
    let focal = two_view_focal_lengths(f, &pp[0], &pp[1], f0).map_err(|err| match err {
        Error::ImaginaryFocalLength { camera, x } => {
            Error::ImaginaryFocalLength { camera: if camera == 0 { cameras.0 } else { cameras.1 }, x }
        }
        other => other,
    })?;
    let pose = relative_pose(f, matches, pp, focal, f0, cameras)?;
    Ok(TwoViewCameras { focal_lengths: focal, ..pose })
}

/// The relative pose of one pair with known focal lengths (pixels): the essential matrix
/// `E = K_j^T F K_i` decomposed with the depth test (Sec. 6 for one pair). Camera j relative
/// to camera i, `|t| = 1`.
pub fn relative_pose(
    f: &Matrix3<f64>,
    matches: PairMatches<'_>,
    pp: [Vector2<f64>; 2],
    focal: [f64; 2],
    f0: f64,
    cameras: (usize, usize),
) -> Result<TwoViewCameras> {
    check_matches(&matches, cameras)?;
    if focal.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(Error::invalid("focal_lengths", format!("must be finite and positive, got {focal:?}")));
    }
    let fp = paper_fundamental(f, &pp[0], &pp[1], f0, "F")?;
    // Eq. (9): E = diag(1, 1, f0/f_i) F diag(1, 1, f0/f_j).
    let e = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, f0 / focal[0])) * fp * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, f0 / focal[1]));
    let [xi, xj] = paper_points(&matches, [&pp[0], &pp[1]], focal);
    let pm = pair_motion(&e, &xi, &xj, cameras)?;
    Ok(TwoViewCameras {
        focal_lengths: focal,
        rotation: pm.rotation.transpose(),
        translation: -(pm.rotation.transpose() * pm.translation),
        sign_margin: pm.sign_margin,
        in_front: pm.in_front,
    })
}
