//! Binding of the entry points in pixels (`threeview::three_view`): the three-view
//! decomposition and the two-view baseline.

use numpy::ndarray::Array1;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use pyo3::types::{PyDict, PyTuple};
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
    if pyclass_results() {
        return three_view_pyclass(py, &res, pp_array.0.as_any(), warnings, res.reliable);
    }
    three_view_result(py, &res, pp_array.0.as_any(), warnings, res.reliable)
}

/// The NamedTuple classes of `threeview.cameras`, each looked up once.
static CAMERA: GILOnceCell<Py<PyAny>> = GILOnceCell::new();
static FOCAL: GILOnceCell<Py<PyAny>> = GILOnceCell::new();
static MOTION: GILOnceCell<Py<PyAny>> = GILOnceCell::new();
static PAIR: GILOnceCell<Py<PyAny>> = GILOnceCell::new();
static THREE_VIEW: GILOnceCell<Py<PyAny>> = GILOnceCell::new();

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

/// Two-view self-calibration (or known focal lengths) and relative pose; see `threeview.two_view`.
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
) -> PyResult<Bound<'py, PyDict>> {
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
    let out = PyDict::new(py);
    out.set_item("focal_lengths", Array1::from_vec(res.focal_lengths.to_vec()).into_pyarray(py))?;
    out.set_item("rotation", matrix3_to_py(py, &res.rotation))?;
    out.set_item("translation", Array1::from_vec(res.translation.as_slice().to_vec()).into_pyarray(py))?;
    out.set_item("sign_margin", res.sign_margin)?;
    out.set_item("in_front", res.in_front)?;
    Ok(out)
}

// PROTOTYPE (measured by bench/compare_result_types.py, then removed): the same result as
// frozen `#[pyclass]` objects holding Rust values, switched on by `_use_pyclass_results`.
static PYCLASS_RESULTS: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

#[pyfunction]
pub(crate) fn _use_pyclass_results(on: bool) {
    PYCLASS_RESULTS.store(on, std::sync::atomic::Ordering::Relaxed);
}

pub(crate) fn pyclass_results() -> bool {
    PYCLASS_RESULTS.load(std::sync::atomic::Ordering::Relaxed)
}

#[pyclass(frozen, name = "Camera", module = "threeview._core")]
pub(crate) struct PyCamera {
    #[pyo3(get)]
    focal_length: f64,
    #[pyo3(get)]
    principal_point: PyObject,
    #[pyo3(get, name = "R")]
    rotation: PyObject,
    #[pyo3(get, name = "t")]
    translation: PyObject,
}

#[pymethods]
impl PyCamera {
    fn __len__(&self) -> usize {
        4
    }

    fn __getitem__(&self, py: Python<'_>, k: usize) -> PyResult<PyObject> {
        match k {
            0 => Ok(self.focal_length.into_pyobject(py)?.into_any().unbind()),
            1 => Ok(self.principal_point.clone_ref(py)),
            2 => Ok(self.rotation.clone_ref(py)),
            3 => Ok(self.translation.clone_ref(py)),
            _ => Err(pyo3::exceptions::PyIndexError::new_err("Camera has 4 fields")),
        }
    }
}

#[pyclass(frozen, name = "FocalDiagnostics", module = "threeview._core")]
pub(crate) struct PyFocal {
    #[pyo3(get)]
    x: (f64, f64, f64),
    #[pyo3(get)]
    cost: f64,
    #[pyo3(get)]
    hessian_eigenvalues: (f64, f64, f64),
    #[pyo3(get)]
    condition: f64,
    #[pyo3(get)]
    weakest_camera: usize,
    #[pyo3(get)]
    iterations: usize,
    #[pyo3(get)]
    converged: bool,
}

#[pyclass(frozen, name = "MotionDiagnostics", module = "threeview._core")]
pub(crate) struct PyMotion {
    #[pyo3(get)]
    iterations: usize,
    #[pyo3(get)]
    converged: bool,
    #[pyo3(get)]
    g_eigenvalues: (f64, f64),
    #[pyo3(get)]
    sign_margins: (f64, f64, f64),
    #[pyo3(get)]
    baseline_conflict: bool,
}

#[pyclass(frozen, name = "PairDiagnostics", module = "threeview._core")]
pub(crate) struct PyPair {
    #[pyo3(get)]
    axis_coplanarity: f64,
    #[pyo3(get)]
    fixating: bool,
    #[pyo3(get)]
    isosceles_asymmetry: f64,
    #[pyo3(get)]
    rotation_deg: f64,
    #[pyo3(get)]
    homography_rms_px: Option<f64>,
    #[pyo3(get)]
    epipolar_rms_px: f64,
}

#[pyclass(frozen, name = "ThreeViewResult", module = "threeview._core")]
pub(crate) struct PyThreeView {
    #[pyo3(get)]
    cameras: Py<PyTuple>,
    #[pyo3(get)]
    f0: f64,
    #[pyo3(get)]
    focal: Py<PyFocal>,
    #[pyo3(get)]
    motion: Py<PyMotion>,
    #[pyo3(get)]
    min_centre_angle_deg: f64,
    #[pyo3(get)]
    warnings: Py<PyTuple>,
    #[pyo3(get)]
    reliable: bool,
    #[pyo3(get)]
    pairs: Py<PyTuple>,
}

fn three_view_pyclass<'py>(
    py: Python<'py>,
    res: &threeview::ThreeViewCameras,
    principal_points: &Bound<'py, PyAny>,
    warnings: Vec<String>,
    reliable: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let (rotations, translations) = poses_to_py(py, &res.cameras);
    let mut cameras = Vec::with_capacity(3);
    for (k, c) in res.cameras.iter().enumerate() {
        let cam = PyCamera {
            focal_length: c.focal_length,
            principal_point: principal_points.get_item(k)?.unbind(),
            rotation: rotations.get_item(k)?.unbind(),
            translation: translations.get_item(k)?.unbind(),
        };
        cameras.push(Bound::new(py, cam)?);
    }
    let d = &res.diagnostics;
    let (fd, mo) = (&d.focal, &d.motion);
    let (x, ev) = (fd.x, fd.hessian_eigenvalues);
    let focal = PyFocal {
        x: (x[0], x[1], x[2]),
        cost: fd.cost,
        hessian_eigenvalues: (ev[0], ev[1], ev[2]),
        condition: fd.condition,
        weakest_camera: fd.weakest_camera,
        iterations: fd.iterations,
        converged: fd.converged,
    };
    let motion = PyMotion {
        iterations: mo.iterations,
        converged: mo.converged,
        g_eigenvalues: (mo.g_eigenvalues[0], mo.g_eigenvalues[1]),
        sign_margins: (mo.sign_margins[0], mo.sign_margins[1], mo.sign_margins[2]),
        baseline_conflict: mo.baseline_conflict,
    };
    let mut pairs = Vec::with_capacity(3);
    for p in &d.pairs {
        pairs.push(Bound::new(
            py,
            PyPair {
                axis_coplanarity: p.axis_coplanarity,
                fixating: p.fixating(),
                isosceles_asymmetry: p.isosceles_asymmetry,
                rotation_deg: p.rotation_deg,
                homography_rms_px: p.homography_rms_px,
                epipolar_rms_px: p.epipolar_rms_px,
            },
        )?);
    }
    let result = PyThreeView {
        cameras: PyTuple::new(py, cameras)?.unbind(),
        f0: d.f0,
        focal: Py::new(py, focal)?,
        motion: Py::new(py, motion)?,
        min_centre_angle_deg: d.min_centre_angle_deg,
        warnings: PyTuple::new(py, warnings)?.unbind(),
        reliable,
        pairs: PyTuple::new(py, pairs)?.unbind(),
    };
    Ok(Bound::new(py, result)?.into_any())
}
