//! Binding of the lens distortion self-calibrated from pairs (`threeview::distortion`).

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use threeview::distortion::{estimate_division, Division, DivisionOptions};
use threeview::PairMatches;

use crate::convert::{named_tuple, points, python_class, run};

static ESTIMATE: GILOnceCell<Py<PyAny>> = GILOnceCell::new();

fn model(py: Python<'_>, lambda: f64, centre: (f64, f64), scale: f64) -> PyResult<Division> {
    run(py, || Division::new(lambda, [centre.0, centre.1], scale))
}

fn to_array<'py>(py: Python<'py>, p: Vec<[f64; 2]>) -> Bound<'py, PyArray2<f64>> {
    let n = p.len();
    Array2::from_shape_vec((n, 2), p.into_iter().flatten().collect()).map_or_else(|_| Array2::zeros((0, 2)), |a| a).into_pyarray(py)
}

/// The pinhole points of distorted pixels; see `threeview.lens.DivisionEstimate.undistort`.
#[pyfunction]
pub(crate) fn division_undistort<'py>(
    py: Python<'py>,
    pixels: PyReadonlyArray2<'py, f64>,
    lambda: f64,
    centre: (f64, f64),
    scale: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let m = model(py, lambda, centre, scale)?;
    let p = points(py, &pixels, "pixels")?;
    Ok(to_array(py, p.iter().map(|d| m.undistort(*d)).collect()))
}

/// The distorted pixels of pinhole points (NaN where the model has none); see `threeview.lens.DivisionEstimate.distort`.
#[pyfunction]
pub(crate) fn division_distort<'py>(
    py: Python<'py>,
    points_u: PyReadonlyArray2<'py, f64>,
    lambda: f64,
    centre: (f64, f64),
    scale: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let m = model(py, lambda, centre, scale)?;
    let p = points(py, &points_u, "points")?;
    Ok(to_array(py, p.iter().map(|u| m.distort(*u).unwrap_or([f64::NAN; 2])).collect()))
}

/// The division model shared by pairs of one lens as `threeview.lens.DivisionEstimate`; see
/// `threeview.lens.estimate_lens`.
#[pyfunction]
#[pyo3(signature = (pairs, centre, scale, inlier_px = 1.5))]
pub(crate) fn estimate_division_model<'py>(
    py: Python<'py>,
    pairs: Vec<(PyReadonlyArray2<'py, f64>, PyReadonlyArray2<'py, f64>)>,
    centre: (f64, f64),
    scale: f64,
    inlier_px: f64,
) -> PyResult<Bound<'py, PyAny>> {
    let owned = pairs
        .iter()
        .enumerate()
        .map(|(k, (a, b))| Ok((points(py, a, &format!("pairs[{k}][0]"))?, points(py, b, &format!("pairs[{k}][1]"))?)))
        .collect::<PyResult<Vec<_>>>()?;
    let opts = DivisionOptions { inlier_px, ..Default::default() };
    let est = run(py, || {
        let views: Vec<_> = owned.iter().map(|(a, b)| PairMatches { points_i: a, points_j: b }).collect();
        estimate_division(&views, [centre.0, centre.1], scale, &opts)
    })?;
    let fields = (
        est.model.lambda,
        est.lambda_std,
        est.pair_dispersion,
        est.model.centre.into_iter().collect::<Vec<_>>(),
        est.model.scale,
        est.rms_px,
        est.rms_px_pinhole,
        est.inliers,
        est.inliers_pinhole,
        est.evaluations,
    );
    named_tuple(py, python_class(py, &ESTIMATE, "threeview.lens", "DivisionEstimate")?, fields)
}
