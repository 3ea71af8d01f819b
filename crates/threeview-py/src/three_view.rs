//! Binding of the entry points in pixels (`threeview::three_view`): the three-view
//! decomposition and the two-view baseline.

use numpy::ndarray::Array1;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use pyo3::types::PyTuple;
use threeview::{ImageGeometry, Options, PairMatches};

// `convert::` spelled out where an argument of the same name shadows the function.
use crate::convert::{self, fundamentals, matrix3, matrix3_to_py, named_tuple, non_negative, pair_points, points, poses_to_py, python_class, run, Copied};

/// Three-view decomposition; see `threeview.decompose` for the documented interface.
#[pyfunction]
#[pyo3(signature = (f01, f02, f12, m01_i, m01_j, m02_i, m02_j, m12_i, m12_j, principal_points, f0,
                    focal_mode = "free", sign_rule = "cheirality", accelerate = true,
                    multi_start = true, max_iterations = 200, pair_weights = (1.0, 1.0, 1.0), motion_pair_weights = (1.0, 1.0, 1.0), focal_lengths = None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn decompose<'py>(
    py: Python<'py>,
    f01: Bound<'py, PyArray2<f64>>,
    f02: Bound<'py, PyArray2<f64>>,
    f12: Bound<'py, PyArray2<f64>>,
    m01_i: Bound<'py, PyArray2<f64>>,
    m01_j: Bound<'py, PyArray2<f64>>,
    m02_i: Bound<'py, PyArray2<f64>>,
    m02_j: Bound<'py, PyArray2<f64>>,
    m12_i: Bound<'py, PyArray2<f64>>,
    m12_j: Bound<'py, PyArray2<f64>>,
    principal_points: Bound<'py, PyArray2<f64>>,
    f0: f64,
    focal_mode: &str,
    sign_rule: &str,
    accelerate: bool,
    multi_start: bool,
    max_iterations: i64,
    pair_weights: (f64, f64, f64),
    motion_pair_weights: (f64, f64, f64),
    focal_lengths: Option<(f64, f64, f64)>,
) -> PyResult<Bound<'py, PyAny>> {
    let [f01, f02, f12, m01_i, m01_j, m02_i, m02_j, m12_i, m12_j] = [f01, f02, f12, m01_i, m01_j, m02_i, m02_j, m12_i, m12_j].map(Copied);
    let pp_array = Copied(principal_points);
    let max_iterations = non_negative(py, max_iterations, "max_iterations")?;
    let f = fundamentals(py, [&f01, &f02, &f12])?;
    let m = pair_points(py, [(&m01_i, &m01_j), (&m02_i, &m02_j), (&m12_i, &m12_j)])?;
    let geometry = ImageGeometry { principal_points: convert::principal_points(py, &pp_array)?, f0 };
    let mut opts = Options { focal_mode: convert::focal_mode(py, focal_mode, focal_lengths)?, ..Options::default() };
    opts.motion.sign_rule = convert::sign_rule(py, sign_rule)?;
    opts.motion.accelerate = accelerate;
    opts.motion.max_iterations = max_iterations;
    opts.focal.multi_start = multi_start;
    opts.pair_weights = [pair_weights.0, pair_weights.1, pair_weights.2];
    opts.motion.pair_weights = [motion_pair_weights.0, motion_pair_weights.1, motion_pair_weights.2];
    let res = run(py, || {
        let pm = |k: usize| PairMatches { points_i: &m[k].0, points_j: &m[k].1 };
        threeview::decompose([&f[0], &f[1], &f[2]], [pm(0), pm(1), pm(2)], &geometry, &opts)
    })?;

    let warnings = res.warnings.iter().map(|w| w.to_string()).collect();
    three_view_result(py, &res, pp_array.0.as_any(), warnings, res.reliable)
}

/// The NamedTuple classes of `threeview.cameras`, each looked up once.
static CAMERA: GILOnceCell<Py<PyAny>> = GILOnceCell::new();
static FOCAL: GILOnceCell<Py<PyAny>> = GILOnceCell::new();
static MOTION: GILOnceCell<Py<PyAny>> = GILOnceCell::new();
static PAIR: GILOnceCell<Py<PyAny>> = GILOnceCell::new();
static THREE_VIEW: GILOnceCell<Py<PyAny>> = GILOnceCell::new();
static TWO_VIEW: GILOnceCell<Py<PyAny>> = GILOnceCell::new();

/// `threeview.ThreeViewResult` of a decomposition; the principal points are rows (views) of
/// the caller's array.
pub(crate) fn three_view_result<'py>(
    py: Python<'py>,
    res: &threeview::ThreeViewCameras,
    principal_points: &Bound<'py, PyAny>,
    warnings: Vec<String>,
    reliable: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let class = |cell, name| python_class(py, cell, "threeview.cameras", name);
    // One array for the three rotations and one for the translations; each camera gets views.
    let (rotations, translations) = poses_to_py(py, &res.cameras);
    let camera = class(&CAMERA, "Camera")?;
    let mut cameras = Vec::with_capacity(3);
    for (k, c) in res.cameras.iter().enumerate() {
        let fields = (c.focal_length, principal_points.get_item(k)?, rotations.get_item(k)?, translations.get_item(k)?);
        cameras.push(named_tuple(py, camera, fields)?);
    }
    let d = &res.diagnostics;
    let (fd, mo) = (&d.focal, &d.motion);
    let (x, ev) = (fd.x, fd.hessian_eigenvalues);
    let focal = named_tuple(
        py,
        class(&FOCAL, "FocalDiagnostics")?,
        ((x[0], x[1], x[2]), fd.cost, (ev[0], ev[1], ev[2]), fd.condition, fd.weakest_camera, fd.iterations, fd.converged),
    )?;
    let motion = named_tuple(
        py,
        class(&MOTION, "MotionDiagnostics")?,
        (
            mo.iterations,
            mo.converged,
            (mo.g_eigenvalues[0], mo.g_eigenvalues[1]),
            (mo.sign_margins[0], mo.sign_margins[1], mo.sign_margins[2]),
            mo.baseline_conflict,
        ),
    )?;
    let pair = class(&PAIR, "PairDiagnostics")?;
    let mut pairs = Vec::with_capacity(3);
    for p in &d.pairs {
        let fields =
            (p.axis_coplanarity, p.fixating(), p.isosceles_asymmetry, p.rotation_deg, p.homography_rms_px, p.epipolar_rms_px);
        pairs.push(named_tuple(py, pair, fields)?);
    }
    let fields = (
        PyTuple::new(py, cameras)?,
        d.f0,
        focal,
        motion,
        d.min_centre_angle_deg,
        PyTuple::new(py, warnings)?,
        reliable,
        PyTuple::new(py, pairs)?,
    );
    named_tuple(py, class(&THREE_VIEW, "ThreeViewResult")?, fields)
}

/// Two-view focal lengths of one pair by Bougnoux's formula; see `threeview.two_view_focal_lengths`.
#[pyfunction]
pub(crate) fn two_view_focal_lengths<'py>(
    py: Python<'py>,
    f: PyReadonlyArray2<'py, f64>,
    principal_points: PyReadonlyArray2<'py, f64>,
    f0: f64,
) -> PyResult<(f64, f64)> {
    let fm = matrix3(py, &f, "F")?;
    let [pp_i, pp_j] = convert::principal_points(py, &principal_points)?;
    let r = run(py, || threeview::two_view_focal_lengths(&fm, &pp_i, &pp_j, f0))?;
    Ok((r[0], r[1]))
}

/// Two-view self-calibration (or known focal lengths) and relative pose as
/// `threeview.cameras.TwoViewResult`; see `threeview.two_view`.
#[pyfunction]
#[pyo3(signature = (f, points_i, points_j, principal_points, f0, cameras, focal_lengths = None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn two_view<'py>(
    py: Python<'py>,
    f: PyReadonlyArray2<'py, f64>,
    points_i: PyReadonlyArray2<'py, f64>,
    points_j: PyReadonlyArray2<'py, f64>,
    principal_points: PyReadonlyArray2<'py, f64>,
    f0: f64,
    cameras: (i64, i64),
    focal_lengths: Option<(f64, f64)>,
) -> PyResult<Bound<'py, PyAny>> {
    let cameras = (non_negative(py, cameras.0, "cameras")?, non_negative(py, cameras.1, "cameras")?);
    let fm = matrix3(py, &f, "F")?;
    let pi = points(py, &points_i, "points_i")?;
    let pj = points(py, &points_j, "points_j")?;
    let pps = convert::principal_points(py, &principal_points)?;
    let res = run(py, || {
        let pm = PairMatches { points_i: &pi, points_j: &pj };
        match focal_lengths {
            Some((a, b)) => threeview::relative_pose(&fm, pm, pps, [a, b], f0, cameras),
            None => threeview::two_view(&fm, pm, pps, f0, cameras),
        }
    })?;
    let fields = (
        cameras,
        Array1::from_vec(res.focal_lengths.to_vec()).into_pyarray(py),
        matrix3_to_py(py, &res.rotation),
        Array1::from_vec(res.translation.as_slice().to_vec()).into_pyarray(py),
        res.sign_margin,
        res.in_front,
    );
    named_tuple(py, python_class(py, &TWO_VIEW, "threeview.cameras", "TwoViewResult")?, fields)
}
