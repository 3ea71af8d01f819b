//! Python bindings of threeview: numpy arrays in, the Python package's result objects (or dicts
//! of numpy arrays) out, Rust errors mapped to the exception classes of `threeview.errors`,
//! panics caught. No math here. This file only registers the functions of the topic modules.

use pyo3::prelude::*;

mod convert;
mod distortion;
mod fundamental;
mod init;
mod matching;
mod points;
mod simulation;
mod three_view;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(three_view::decompose, m)?)?;
    m.add_function(wrap_pyfunction!(three_view::two_view, m)?)?;
    m.add_function(wrap_pyfunction!(three_view::two_view_focal_lengths, m)?)?;
    m.add_function(wrap_pyfunction!(distortion::division_undistort, m)?)?;
    m.add_function(wrap_pyfunction!(distortion::division_distort, m)?)?;
    m.add_function(wrap_pyfunction!(distortion::estimate_division_model, m)?)?;
    m.add_function(wrap_pyfunction!(fundamental::fundamental_8point, m)?)?;
    m.add_function(wrap_pyfunction!(fundamental::fundamental_optimal, m)?)?;
    m.add_function(wrap_pyfunction!(fundamental::find_fundamental, m)?)?;
    m.add_function(wrap_pyfunction!(simulation::paper_scene, m)?)?;
    m.add_function(wrap_pyfunction!(simulation::paper_trials, m)?)?;
    m.add_function(wrap_pyfunction!(points::correct_and_triangulate, m)?)?;
    m.add_function(wrap_pyfunction!(points::reconstruct_points, m)?)?;
    m.add_function(wrap_pyfunction!(points::rescale_from_tracks, m)?)?;
    m.add_function(wrap_pyfunction!(points::refine_on_matches, m)?)?;
    m.add_function(wrap_pyfunction!(init::initialise, m)?)?;
    m.add_function(wrap_pyfunction!(init::init_options, m)?)?;
    m.add_function(wrap_pyfunction!(init::transfer_matches, m)?)?;
    m.add_function(wrap_pyfunction!(matching::mutual_ratio_matches, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
