//! Binding of the fundamental matrices from matches (`threeview::fundamental`, `threeview::robust`).

use numpy::ndarray::Array1;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{matrix3_to_py, non_negative, points, principal_points, run};

/// Normalised 8-point fundamental matrix; see `threeview.fundamental_8point`.
#[pyfunction]
pub(crate) fn fundamental_8point<'py>(
    py: Python<'py>,
    points_i: PyReadonlyArray2<'py, f64>,
    points_j: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let pi = points(py, &points_i, "points_i")?;
    let pj = points(py, &points_j, "points_j")?;
    let f = run(py, || threeview::fundamental::eight_point(&pi, &pj))?;
    Ok(matrix3_to_py(py, &f))
}

/// Maximum-likelihood F of inlier matches (EFNS); see `threeview.fundamental_optimal`.
#[pyfunction]
pub(crate) fn fundamental_optimal<'py>(
    py: Python<'py>,
    points_i: PyReadonlyArray2<'py, f64>,
    points_j: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let pi = points(py, &points_i, "points_i")?;
    let pj = points(py, &points_j, "points_j")?;
    let r = run(py, || threeview::fundamental::optimal_fundamental(&pi, &pj, &Default::default()))?;
    let out = PyDict::new(py);
    out.set_item("F", matrix3_to_py(py, &r.f))?;
    out.set_item("rms_px", r.rms_px)?;
    out.set_item("efns_iterations", r.efns_iterations)?;
    out.set_item("outer_iterations", r.outer_iterations)?;
    out.set_item("converged", r.converged)?;
    out.set_item("fallback", r.fallback)?;
    Ok(out)
}

/// Robust F (LO-RANSAC + EFNS); see `threeview.find_fundamental`.
#[pyfunction]
#[pyo3(signature = (points_i, points_j, threshold, confidence, max_iterations, seed, refine, real_focal_pp = None, f0 = 0.0))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn find_fundamental<'py>(
    py: Python<'py>,
    points_i: PyReadonlyArray2<'py, f64>,
    points_j: PyReadonlyArray2<'py, f64>,
    threshold: f64,
    confidence: f64,
    max_iterations: i64,
    seed: i64,
    refine: bool,
    real_focal_pp: Option<PyReadonlyArray2<'py, f64>>,
    f0: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let max_iterations = non_negative(py, max_iterations, "max_iterations")?;
    let seed = non_negative(py, seed, "seed")? as u64;
    let pi = points(py, &points_i, "points1")?;
    let pj = points(py, &points_j, "points2")?;
    let check = match real_focal_pp {
        Some(pp) => Some(threeview::robust::RealFocalCheck { principal_points: principal_points(py, &pp)?, f0 }),
        None => None,
    };
    let opts = threeview::robust::RansacOptions { threshold, confidence, max_iterations, seed, real_focal_check: check, refine };
    let r = run(py, || threeview::robust::find_fundamental(&pi, &pj, &opts))?;
    let out = PyDict::new(py);
    out.set_item("F", matrix3_to_py(py, &r.f))?;
    out.set_item("mask", Array1::from_vec(r.inliers.clone()).into_pyarray(py))?;
    out.set_item("num_inliers", r.num_inliers)?;
    out.set_item("mean_sampson_px", r.mean_sampson_px)?;
    out.set_item("iterations", r.iterations)?;
    out.set_item("degenerate_samples", r.degenerate_samples)?;
    out.set_item("imaginary_rejected", r.imaginary_rejected)?;
    out.set_item("local_optimisations", r.local_optimisations)?;
    out.set_item("refined", r.refined)?;
    Ok(out)
}
