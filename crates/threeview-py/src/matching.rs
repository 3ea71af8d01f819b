//! Binding of descriptor matching (`threeview::matching`).

use crate::convert::{invalid, run};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;

/// Exact mutual nearest neighbours with the ratio test; see `threeview.matching.mutual_ratio_matches`.
#[pyfunction]
pub(crate) fn mutual_ratio_matches<'py>(
    py: Python<'py>,
    desc_a: PyReadonlyArray2<'py, f32>,
    desc_b: PyReadonlyArray2<'py, f32>,
    ratio: f32,
) -> PyResult<Bound<'py, PyArray2<i64>>> {
    let (dim_a, dim_b) = (desc_a.as_array().ncols(), desc_b.as_array().ncols());
    if dim_a != dim_b {
        return Err(invalid(py, "descriptors", &format!("have {dim_a} and {dim_b} values per row")));
    }
    let a = desc_a.as_slice().map_err(|_| invalid(py, "desc_a", "must be a C-contiguous float32 array"))?;
    let b = desc_b.as_slice().map_err(|_| invalid(py, "desc_b", "must be a C-contiguous float32 array"))?;
    let matches = run(py, || threeview::matching::mutual_ratio_matches(a, b, dim_a, ratio))?;
    Ok(Array2::from_shape_fn((matches.len(), 2), |(r, k)| matches[r][k] as i64).into_pyarray(py))
}
