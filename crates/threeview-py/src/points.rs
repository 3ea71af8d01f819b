//! Binding of the points and the cameras' refinements on them (`threeview::points`,
//! `threeview::scale`, `threeview::refine`).

use nalgebra::Vector2;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use threeview::PairMatches;

use crate::convert::{self, refs, CameraArrays, Three, invalid, non_negative, pair_index_pairs, pair_points, run, set_poses};

fn points_to_dict<'py>(py: Python<'py>, pts: &[threeview::points::Point]) -> PyResult<Bound<'py, PyDict>> {
    let n = pts.len();
    let (mut xyz, mut corrected) = (Vec::with_capacity(3 * n), Vec::with_capacity(6 * n));
    let (mut err, mut err_raw, mut source, mut converged) =
        (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
    for p in pts {
        xyz.extend_from_slice(p.xyz.as_slice());
        for c in &p.corrected {
            corrected.extend_from_slice(&c.unwrap_or([f64::NAN; 2]));
        }
        err.push(p.error_px);
        err_raw.push(p.error_uncorrected_px);
        source.push(match p.source {
            threeview::tracks::Source::ThreeView => 3i8,
            threeview::tracks::Source::Pair(k) => k as i8,
        });
        converged.push(p.converged);
    }
    let shape_err = |e: numpy::ndarray::ShapeError| invalid(py, "points", &e.to_string());
    let out = PyDict::new(py);
    out.set_item("xyz", Array2::from_shape_vec((n, 3), xyz).map_err(shape_err)?.into_pyarray(py))?;
    out.set_item("corrected", Array3::from_shape_vec((n, 3, 2), corrected).map_err(shape_err)?.into_pyarray(py))?;
    out.set_item("error_px", Array1::from_vec(err).into_pyarray(py))?;
    out.set_item("error_uncorrected_px", Array1::from_vec(err_raw).into_pyarray(py))?;
    out.set_item("source", Array1::from_vec(source).into_pyarray(py))?;
    out.set_item("converged", Array1::from_vec(converged).into_pyarray(py))?;
    Ok(out)
}

/// Optimal correction and triangulation of observations (N, 3, 2), NaN rows = not seen.
#[pyfunction]
#[pyo3(signature = (cameras, observations, parallel = true, uncorrected_error = true))]
pub(crate) fn correct_and_triangulate<'py>(
    py: Python<'py>,
    cameras: CameraArrays<'py>,
    observations: PyReadonlyArray3<'py, f64>,
    parallel: bool,
    uncorrected_error: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let cams = cameras.cameras(py)?;
    let o = observations.as_array();
    if o.shape()[1..] != [3, 2] {
        return Err(invalid(py, "observations", &format!("must have shape (N, 3, 2), got {:?}", o.shape())));
    }
    let flat: Vec<f64> = match o.as_slice() {
        Some(s) => s.to_vec(),
        None => o.iter().copied().collect(),
    };
    let mut obs = Vec::with_capacity(o.shape()[0]);
    for (k, chunk) in flat.chunks_exact(6).enumerate() {
        let mut row: threeview::points::Observation = [None; 3];
        for v in 0..3 {
            let (x, y) = (chunk[2 * v], chunk[2 * v + 1]);
            match (x.is_nan(), y.is_nan()) {
                (true, true) => {}
                (false, false) => row[v] = Some([x, y]),
                _ => return Err(invalid(py, "observations", &format!("point {k}, view {v}: only one coordinate is NaN"))),
            }
        }
        obs.push(row);
    }
    let opts = threeview::points::PointOptions { parallel, uncorrected_error, ..Default::default() };
    let pts = run(py, || threeview::points::correct_and_triangulate(&cams, &obs, &opts))?;
    points_to_dict(py, &pts)
}

/// The distance of camera `free` from camera `anchor` refitted on three-view tracks (N, 3, 2).
#[pyfunction]
#[pyo3(signature = (cameras, tracks, free, anchor, inlier_px = 4.0))]
pub(crate) fn rescale_from_tracks<'py>(
    py: Python<'py>,
    cameras: CameraArrays<'py>,
    tracks: PyReadonlyArray3<'py, f64>,
    free: usize,
    anchor: usize,
    inlier_px: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let cams = cameras.cameras(py)?;
    let tracks = convert::tracks(py, &tracks)?;
    if tracks.iter().flatten().flatten().any(|v| !v.is_finite()) {
        return Err(invalid(py, "tracks", "must be finite (every track is seen in all three views)"));
    }
    let rows: Vec<[Vector2<f64>; 3]> = tracks.iter().map(|t| t.map(|[x, y]| Vector2::new(x, y))).collect();
    let (out_cams, fit) = run(py, || threeview::scale::rescale_from_tracks(&cams, free, anchor, &rows, inlier_px))?;
    let out = PyDict::new(py);
    set_poses(&out, &out_cams)?;
    out.set_item("distance", fit.distance)?;
    out.set_item("previous_distance", fit.previous_distance)?;
    out.set_item("inliers", fit.inliers)?;
    out.set_item("rms_px", fit.rms_px)?;
    Ok(out)
}

/// The three cameras refined jointly on the pairwise matches (`threeview::refine`).
#[pyfunction]
#[pyo3(signature = (cameras, matches,
                    initial_inliers = None, tracks = None, focal_fit = "free", loss_scale_px = 1.0, inlier_px = 1.0,
                    reselections = 2, max_iterations = 50, focal_prior = None, focal_prior_log_sigma = 0.3))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn refine_on_matches<'py>(
    py: Python<'py>,
    cameras: CameraArrays<'py>,
    matches: Three<(PyReadonlyArray2<'py, f64>, PyReadonlyArray2<'py, f64>)>,
    initial_inliers: Option<(PyReadonlyArray1<'py, bool>, PyReadonlyArray1<'py, bool>, PyReadonlyArray1<'py, bool>)>,
    tracks: Option<PyReadonlyArray3<'py, f64>>,
    focal_fit: &str,
    loss_scale_px: f64,
    inlier_px: f64,
    reselections: i64,
    max_iterations: i64,
    focal_prior: Option<PyReadonlyArray1<'py, f64>>,
    focal_prior_log_sigma: f64,
) -> PyResult<Bound<'py, PyDict>> {
    use threeview::refine::{EpipolarOptions, FocalFit, FocalPrior};
    let cams = cameras.cameras(py)?;
    let focal = match focal_fit {
        "free" => FocalFit::Free,
        "shared" => FocalFit::Shared,
        "held" => FocalFit::Held,
        other => return Err(invalid(py, "focal_fit", &format!("{other:?} is not one of 'free', 'shared', 'held'"))),
    };
    let opts = EpipolarOptions {
        focal,
        loss_scale_px,
        inlier_px,
        reselections: non_negative(py, reselections, "reselections")?,
        max_iterations: non_negative(py, max_iterations, "max_iterations")?,
        focal_prior: match &focal_prior {
            None => None,
            Some(f) => {
                let f = f.as_array();
                if f.len() != 3 {
                    return Err(invalid(py, "focal_prior", &format!("must have 3 values, got {}", f.len())));
                }
                Some(FocalPrior { focal: [f[0], f[1], f[2]], log_sigma: focal_prior_log_sigma })
            }
        },
    };
    let pts = pair_points(py, refs(&matches).map(|(i, j)| (i, j)))?;
    let flags = initial_inliers.map(|(a, b, c)| [a, b, c].map(|f| f.as_array().to_vec()));
    let track_rows = match &tracks {
        None => Vec::new(),
        Some(t) => convert::tracks(py, t)?,
    };
    let fit = run(py, || {
        let views = [0, 1, 2].map(|k| PairMatches { points_i: &pts[k].0, points_j: &pts[k].1 });
        threeview::refine::refine_on_matches(&cams, &views, flags.as_ref(), &track_rows, &opts)
    })?;
    let out = PyDict::new(py);
    out.set_item("focal", Array1::from_iter(fit.cameras.iter().map(|c| c.focal_length)).into_pyarray(py))?;
    set_poses(&out, &fit.cameras)?;
    let inliers: Vec<_> = fit.inliers.iter().map(|f| Array1::from_vec(f.clone()).into_pyarray(py)).collect();
    out.set_item("inliers", inliers)?;
    out.set_item("rms_start_px", fit.rms_start_px)?;
    out.set_item("rms_px", fit.rms_px)?;
    out.set_item("iterations", fit.iterations)?;
    out.set_item("converged", fit.converged)?;
    out.set_item("focal_std", fit.focal_std.to_vec())?;
    out.set_item("cost", fit.cost)?;
    Ok(out)
}

/// Tracks, correction, triangulation and mirror resolution from keypoints and index matches.
#[pyfunction]
#[pyo3(signature = (cameras, keypoints, matches, parallel = true, resolve_mirror = true))]
pub(crate) fn reconstruct_points<'py>(
    py: Python<'py>,
    cameras: CameraArrays<'py>,
    keypoints: Three<PyReadonlyArray2<'py, f64>>,
    matches: Three<PyReadonlyArray2<'py, i64>>,
    parallel: bool,
    resolve_mirror: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let cams = cameras.cameras(py)?;
    let kp = convert::keypoints(py, refs(&keypoints))?;
    let m = pair_index_pairs(py, refs(&matches), "matches")?;
    let opts = threeview::points::PointOptions { parallel, resolve_mirror, uncorrected_error: true };
    let rec = run(py, || threeview::points::reconstruct_points(&cams, [&kp[0], &kp[1], &kp[2]], [&m[0], &m[1], &m[2]], &opts))?;
    reconstruction_to_dict(py, &rec)
}

/// Points, track keypoint ids (-1: not seen) and the (possibly mirrored) cameras' poses.
pub(crate) fn reconstruction_to_dict<'py>(py: Python<'py>, rec: &threeview::points::Reconstruction) -> PyResult<Bound<'py, PyDict>> {
    let out = points_to_dict(py, &rec.points)?;
    let n = rec.points.len();
    let ids = Array2::from_shape_fn((n, 3), |(k, v)| rec.tracks.keypoints[k][v].map_or(-1i64, |i| i as i64));
    out.set_item("keypoint_ids", ids.into_pyarray(py))?;
    set_poses(&out, &rec.cameras)?;
    out.set_item("mirrored", rec.mirrored)?;
    out.set_item("inconsistent_tracks", rec.tracks.inconsistent)?;
    out.set_item("duplicate_matches", rec.tracks.duplicates)?;
    Ok(out)
}
