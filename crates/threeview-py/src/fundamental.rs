//! Binding of the fundamental matrices from matches (`threeview::fundamental`, `threeview::robust`).

use numpy::ndarray::Array1;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;

use crate::convert::{matrix3_to_py, named_tuple, non_negative, points, principal_points, python_class, run};

/// The NamedTuple classes of `threeview.fundamental`, each looked up once.
static OPTIMAL: GILOnceCell<Py<PyAny>> = GILOnceCell::new();
static RESULT: GILOnceCell<Py<PyAny>> = GILOnceCell::new();
static INFO: GILOnceCell<Py<PyAny>> = GILOnceCell::new();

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

/// Maximum-likelihood F of inlier matches (EFNS) as `threeview.fundamental.OptimalFundamental`;
/// see `threeview.fundamental_optimal`.
#[pyfunction]
pub(crate) fn fundamental_optimal<'py>(
    py: Python<'py>,
    points_i: PyReadonlyArray2<'py, f64>,
    points_j: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyAny>> {
    let pi = points(py, &points_i, "points_i")?;
    let pj = points(py, &points_j, "points_j")?;
    let r = run(py, || threeview::fundamental::optimal_fundamental(&pi, &pj, &Default::default()))?;
    let fields = (matrix3_to_py(py, &r.f), r.rms_px, r.efns_iterations, r.outer_iterations, r.converged, r.fallback);
    named_tuple(py, python_class(py, &OPTIMAL, "threeview.fundamental", "OptimalFundamental")?, fields)
}

/// Robust F (LO-RANSAC + EFNS) as `threeview.fundamental.FundamentalResult`; see `threeview.find_fundamental`.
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
) -> PyResult<Bound<'py, PyAny>> {
    let max_iterations = non_negative(py, max_iterations, "max_iterations")?;
    let seed = non_negative(py, seed, "seed")? as u64;
    let pi = points(py, &points_i, "points1")?;
    let pj = points(py, &points_j, "points2")?;
    let check = match real_focal_pp {
        Some(pp) => Some(threeview::ransac::RealFocalCheck { principal_points: principal_points(py, &pp)?, f0 }),
        None => None,
    };
    let opts = threeview::ransac::RansacOptions { threshold, confidence, max_iterations, seed, real_focal_check: check, refine };
    let r = run(py, || threeview::ransac::find_fundamental(&pi, &pj, &opts))?;
    let info = (r.num_inliers, r.mean_sampson_px, r.iterations, r.degenerate_samples, r.imaginary_rejected, r.local_optimisations, r.refined);
    let info = named_tuple(py, python_class(py, &INFO, "threeview.fundamental", "FundamentalInfo")?, info)?;
    let fields = (matrix3_to_py(py, &r.f), Array1::from_vec(r.inliers).into_pyarray(py), info);
    named_tuple(py, python_class(py, &RESULT, "threeview.fundamental", "FundamentalResult")?, fields)
}
