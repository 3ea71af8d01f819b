//! Python bindings of threeview: numpy arrays in, dicts of numpy arrays out, Rust errors mapped
//! to the exception classes of `threeview.errors`, panics caught. No math here.

use std::panic::{catch_unwind, AssertUnwindSafe};

use nalgebra::{Matrix3, Vector2};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;
use pyo3::IntoPyObjectExt;
use pyo3::sync::GILOnceCell;
use pyo3::types::{PyDict, PyTuple};
use threeview::motion::SignRule;
use threeview::{Error, FocalMode, ImageGeometry, Options, PairMatches};

mod init;

/// An exception of `threeview.errors` built as `cls(message, **kwargs)`.
fn py_error(py: Python<'_>, class: &str, message: &str, kwargs: &[(&str, PyObject)]) -> PyErr {
    let built = (|| -> PyResult<Bound<'_, PyAny>> {
        let cls = py.import("threeview.errors")?.getattr(class)?;
        let kw = PyDict::new(py);
        for (k, v) in kwargs {
            kw.set_item(*k, v)?;
        }
        cls.call((message,), Some(&kw))
    })();
    match built {
        Ok(exc) => PyErr::from_value(exc),
        Err(e) => e,
    }
}

fn obj<'py, T: IntoPyObjectExt<'py>>(py: Python<'py>, v: T) -> PyObject {
    v.into_py_any(py).unwrap_or_else(|_| py.None())
}

fn to_py_err(py: Python<'_>, err: Error) -> PyErr {
    let msg = err.to_string();
    match err {
        Error::InvalidInput { argument, .. } => py_error(py, "InvalidInputError", &msg, &[("argument", obj(py, argument))]),
        Error::TooFewMatches { pair, got, needed } => py_error(
            py,
            "TooFewMatchesError",
            &msg,
            &[("pair", obj(py, pair)), ("got", obj(py, got)), ("needed", obj(py, needed))],
        ),
        Error::ImaginaryFocalLength { camera, .. } => {
            py_error(py, "ImaginaryFocalLengthError", &msg, &[("camera", obj(py, camera))])
        }
        Error::DegenerateConfiguration { .. } => py_error(py, "DegenerateConfigurationError", &msg, &[]),
        Error::NotConverged { .. } => py_error(py, "ConvergenceError", &msg, &[]),
    }
}

fn invalid(py: Python<'_>, argument: &str, problem: &str) -> PyErr {
    to_py_err(py, Error::InvalidInput { argument: argument.into(), problem: problem.into() })
}

/// A count or index from Python: a negative value is an InvalidInputError, not an OverflowError.
fn non_negative(py: Python<'_>, v: i64, name: &str) -> PyResult<usize> {
    usize::try_from(v).map_err(|_| invalid(py, name, &format!("{v} is negative")))
}

/// Runs `f` without the GIL, turning a panic into `threeview.errors.InternalError`.
fn run<T: Send>(py: Python<'_>, f: impl FnOnce() -> threeview::Result<T> + Send) -> PyResult<T> {
    match py.allow_threads(|| catch_unwind(AssertUnwindSafe(f))) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(to_py_err(py, e)),
        Err(_) => Err(py_error(py, "InternalError", "internal error in the threeview core (a bug: please report it)", &[])),
    }
}

/// A 2-D float64 numpy array that a conversion reads (and copies) while holding the GIL.
trait View2 {
    fn view(&self) -> numpy::ndarray::ArrayView2<'_, f64>;
}

impl View2 for PyReadonlyArray2<'_, f64> {
    fn view(&self) -> numpy::ndarray::ArrayView2<'_, f64> {
        self.as_array()
    }
}

/// An argument of the hot `decompose` call taken without numpy's borrow tracking (about 0.3 us
/// per array, 10 arrays a call): it is only read, and copied into Rust values before the GIL is
/// released, so no Python code can change it meanwhile and no Rust code holds a mutable view.
struct Copied<'py>(Bound<'py, numpy::PyArray2<f64>>);

impl View2 for Copied<'_> {
    fn view(&self) -> numpy::ndarray::ArrayView2<'_, f64> {
        // SAFETY: see the type's comment: read under the GIL, never aliased mutably from Rust.
        unsafe { self.0.as_array() }
    }
}

fn matrix3(py: Python<'_>, a: &impl View2, name: &str) -> PyResult<Matrix3<f64>> {
    let v = a.view();
    if v.shape() != [3, 3] {
        return Err(invalid(py, name, &format!("must have shape (3, 3), got {:?}", v.shape())));
    }
    Ok(Matrix3::from_fn(|i, j| v[[i, j]]))
}

fn points(py: Python<'_>, a: &impl View2, name: &str) -> PyResult<Vec<[f64; 2]>> {
    let v = a.view();
    if v.ncols() != 2 {
        return Err(invalid(py, name, &format!("must have shape (N, 2), got {:?}", v.shape())));
    }
    Ok(match v.as_slice() {
        Some(s) => s.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
        None => v.rows().into_iter().map(|r| [r[0], r[1]]).collect(),
    })
}

fn vec2(py: Python<'_>, a: &impl View2, name: &str) -> PyResult<Vec<Vector2<f64>>> {
    Ok(points(py, a, name)?.into_iter().map(|p| Vector2::new(p[0], p[1])).collect())
}

fn mat_to_py<'py>(py: Python<'py>, m: &Matrix3<f64>) -> PyObject {
    obj(py, Array2::from_shape_fn((3, 3), |(i, j)| m[(i, j)]).into_pyarray(py))
}

fn vec_to_py<'py>(py: Python<'py>, v: &[f64]) -> PyObject {
    obj(py, Array1::from_vec(v.to_vec()).into_pyarray(py))
}

fn parse_focal_mode(py: Python<'_>, s: &str) -> PyResult<FocalMode> {
    match s {
        "free" => Ok(FocalMode::Free),
        "equal" | "equal-minimise" => Ok(FocalMode::EqualMinimise),
        "equal-project" => Ok(FocalMode::EqualProject),
        _ => Err(invalid(py, "focal_mode", &format!("'{s}' is not one of 'free', 'equal', 'equal-project'"))),
    }
}

fn parse_sign_rule(py: Python<'_>, s: &str) -> PyResult<SignRule> {
    match s {
        "cheirality" => Ok(SignRule::Cheirality),
        "paper" => Ok(SignRule::Paper),
        _ => Err(invalid(py, "sign_rule", &format!("'{s}' is not one of 'cheirality', 'paper'"))),
    }
}

/// Three-view decomposition; see `threeview.decompose` for the documented interface.
#[pyfunction]
#[pyo3(signature = (f01, f02, f12, m01_i, m01_j, m02_i, m02_j, m12_i, m12_j, principal_points, f0,
                    focal_mode = "free", sign_rule = "cheirality", accelerate = true,
                    multi_start = true, max_iterations = 200, pair_weights = (1.0, 1.0, 1.0), motion_pair_weights = (1.0, 1.0, 1.0), focal_lengths = None))]
#[allow(clippy::too_many_arguments)]
fn decompose<'py>(
    py: Python<'py>,
    f01: Bound<'py, numpy::PyArray2<f64>>,
    f02: Bound<'py, numpy::PyArray2<f64>>,
    f12: Bound<'py, numpy::PyArray2<f64>>,
    m01_i: Bound<'py, numpy::PyArray2<f64>>,
    m01_j: Bound<'py, numpy::PyArray2<f64>>,
    m02_i: Bound<'py, numpy::PyArray2<f64>>,
    m02_j: Bound<'py, numpy::PyArray2<f64>>,
    m12_i: Bound<'py, numpy::PyArray2<f64>>,
    m12_j: Bound<'py, numpy::PyArray2<f64>>,
    principal_points: Bound<'py, numpy::PyArray2<f64>>,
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
    let f = [matrix3(py, &f01, "F01")?, matrix3(py, &f02, "F02")?, matrix3(py, &f12, "F12")?];
    let m = [
        (points(py, &m01_i, "matches01")?, points(py, &m01_j, "matches01")?),
        (points(py, &m02_i, "matches02")?, points(py, &m02_j, "matches02")?),
        (points(py, &m12_i, "matches12")?, points(py, &m12_j, "matches12")?),
    ];
    let pps = vec2(py, &pp_array, "principal_points")?;
    if pps.len() != 3 {
        return Err(invalid(py, "principal_points", "must have shape (3, 2)"));
    }
    let geometry = ImageGeometry { principal_points: [pps[0], pps[1], pps[2]], f0 };
    let mode = match focal_lengths {
        Some((a, b, c)) => FocalMode::Known([a, b, c]),
        None => parse_focal_mode(py, focal_mode)?,
    };
    let mut opts = Options { focal_mode: mode, ..Options::default() };
    opts.motion.sign_rule = parse_sign_rule(py, sign_rule)?;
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

/// The NamedTuple classes of `threeview.cameras`, looked up once: results are built as those
/// objects here, positionally, not as dicts for Python to re-wrap (issue 20: the dicts and
/// their re-wrapping were half of the Python call's overhead).
struct ResultTypes {
    /// `tuple.__new__`: builds a NamedTuple from a tuple of its fields in C, as its `_make`
    /// does, without the Python-level `__new__` of the class (~0.5 us per object).
    tuple_new: Py<PyAny>,
    camera: Py<PyAny>,
    focal: Py<PyAny>,
    motion: Py<PyAny>,
    pair: Py<PyAny>,
    three_view: Py<PyAny>,
}

static RESULT_TYPES: GILOnceCell<ResultTypes> = GILOnceCell::new();

fn result_types(py: Python<'_>) -> PyResult<&ResultTypes> {
    RESULT_TYPES.get_or_try_init(py, || {
        let m = py.import("threeview.cameras")?;
        let get = |name: &str| m.getattr(name).map(Bound::unbind);
        Ok(ResultTypes {
            tuple_new: py.get_type::<PyTuple>().getattr("__new__")?.unbind(),
            camera: get("Camera")?,
            focal: get("FocalDiagnostics")?,
            motion: get("MotionDiagnostics")?,
            pair: get("PairDiagnostics")?,
            three_view: get("ThreeViewResult")?,
        })
    })
}

/// `threeview.ThreeViewResult` of a decomposition; the principal points are rows (views) of
/// the caller's array.
fn three_view_result<'py>(
    py: Python<'py>,
    res: &threeview::ThreeViewCameras,
    principal_points: &Bound<'py, PyAny>,
    warnings: Vec<String>,
    reliable: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let types = result_types(py)?;
    let make = |class: &Py<PyAny>, fields: Bound<'py, PyTuple>| types.tuple_new.bind(py).call1((class.bind(py), fields));
    // One array for the three rotations and one for the translations; each camera gets views.
    let cams = &res.cameras;
    let rotations = Array3::from_shape_fn((3, 3, 3), |(k, i, j)| cams[k].rotation[(i, j)]).into_pyarray(py).into_any();
    let translations = Array2::from_shape_fn((3, 3), |(k, i)| cams[k].translation[i]).into_pyarray(py).into_any();
    let mut cameras = Vec::with_capacity(3);
    for (k, c) in cams.iter().enumerate() {
        let fields = (c.focal_length, principal_points.get_item(k)?, rotations.get_item(k)?, translations.get_item(k)?);
        cameras.push(make(&types.camera, fields.into_pyobject(py)?)?);
    }
    let d = &res.diagnostics;
    let (fd, mo) = (&d.focal, &d.motion);
    let (x, ev) = (fd.x, fd.hessian_eigenvalues);
    let focal = make(
        &types.focal,
        ((x[0], x[1], x[2]), fd.cost, (ev[0], ev[1], ev[2]), fd.condition, fd.weakest_camera, fd.iterations, fd.converged)
            .into_pyobject(py)?,
    )?;
    let motion = make(
        &types.motion,
        (
            mo.iterations,
            mo.converged,
            (mo.g_eigenvalues[0], mo.g_eigenvalues[1]),
            (mo.sign_margins[0], mo.sign_margins[1], mo.sign_margins[2]),
            mo.baseline_conflict,
        )
            .into_pyobject(py)?,
    )?;
    let mut pairs = Vec::with_capacity(3);
    for p in &d.pairs {
        let fields =
            (p.axis_coplanarity, p.fixating(), p.isosceles_asymmetry, p.rotation_deg, p.homography_rms_px, p.epipolar_rms_px);
        pairs.push(make(&types.pair, fields.into_pyobject(py)?)?);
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
    make(&types.three_view, fields.into_pyobject(py)?)
}

/// Two-view focal lengths of one pair by Bougnoux's formula; see `threeview.two_view_focal_lengths`.
#[pyfunction]
fn two_view_focal_lengths<'py>(
    py: Python<'py>,
    f: PyReadonlyArray2<'py, f64>,
    principal_points: PyReadonlyArray2<'py, f64>,
    f0: f64,
) -> PyResult<(f64, f64)> {
    let fm = matrix3(py, &f, "F")?;
    let pps = vec2(py, &principal_points, "principal_points")?;
    if pps.len() != 2 {
        return Err(invalid(py, "principal_points", "must have shape (2, 2)"));
    }
    let r = run(py, || threeview::two_view_focal_lengths(&fm, &pps[0], &pps[1], f0))?;
    Ok((r[0], r[1]))
}

/// Two-view self-calibration (or known focal lengths) and relative pose; see `threeview.two_view`.
#[pyfunction]
#[pyo3(signature = (f, points_i, points_j, principal_points, f0, cameras, focal_lengths = None))]
#[allow(clippy::too_many_arguments)]
fn two_view<'py>(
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
    let pps = vec2(py, &principal_points, "principal_points")?;
    if pps.len() != 2 {
        return Err(invalid(py, "principal_points", "must have shape (2, 2)"));
    }
    let res = run(py, || {
        let pm = PairMatches { points_i: &pi, points_j: &pj };
        match focal_lengths {
            Some((a, b)) => threeview::relative_pose(&fm, pm, [pps[0], pps[1]], [a, b], f0, cameras),
            None => threeview::two_view(&fm, pm, [pps[0], pps[1]], f0, cameras),
        }
    })?;
    let out = PyDict::new(py);
    out.set_item("focal_lengths", vec_to_py(py, &res.focal_lengths))?;
    out.set_item("rotation", mat_to_py(py, &res.rotation))?;
    out.set_item("translation", vec_to_py(py, res.translation.as_slice()))?;
    out.set_item("sign_margin", res.sign_margin)?;
    out.set_item("in_front", res.in_front)?;
    Ok(out)
}

/// Normalised 8-point fundamental matrix; see `threeview.fundamental_8point`.
#[pyfunction]
fn fundamental_8point<'py>(
    py: Python<'py>,
    points_i: PyReadonlyArray2<'py, f64>,
    points_j: PyReadonlyArray2<'py, f64>,
) -> PyResult<PyObject> {
    let pi = points(py, &points_i, "points_i")?;
    let pj = points(py, &points_j, "points_j")?;
    let f = run(py, || threeview::fundamental::eight_point(&pi, &pj))?;
    Ok(mat_to_py(py, &f))
}

fn cameras_from_arrays<'py>(
    py: Python<'py>,
    focal: &PyReadonlyArray1<'py, f64>,
    pp: &PyReadonlyArray2<'py, f64>,
    rot: &PyReadonlyArray3<'py, f64>,
    tr: &PyReadonlyArray2<'py, f64>,
) -> PyResult<[threeview::Camera; 3]> {
    let (f, p, r, t) = (focal.as_array(), pp.as_array(), rot.as_array(), tr.as_array());
    if f.shape() != [3] || p.shape() != [3, 2] || r.shape() != [3, 3, 3] || t.shape() != [3, 3] {
        return Err(invalid(py, "cameras", "need focal (3,), principal points (3, 2), R (3, 3, 3), t (3, 3)"));
    }
    Ok([0, 1, 2].map(|k| threeview::Camera {
        focal_length: f[k],
        principal_point: Vector2::new(p[[k, 0]], p[[k, 1]]),
        rotation: Matrix3::from_fn(|i, j| r[[k, i, j]]),
        translation: nalgebra::Vector3::new(t[[k, 0]], t[[k, 1]], t[[k, 2]]),
    }))
}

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
#[pyo3(signature = (focal, principal_points, rotations, translations, observations, parallel = true, uncorrected_error = true))]
fn correct_and_triangulate<'py>(
    py: Python<'py>,
    focal: PyReadonlyArray1<'py, f64>,
    principal_points: PyReadonlyArray2<'py, f64>,
    rotations: PyReadonlyArray3<'py, f64>,
    translations: PyReadonlyArray2<'py, f64>,
    observations: PyReadonlyArray3<'py, f64>,
    parallel: bool,
    uncorrected_error: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let cams = cameras_from_arrays(py, &focal, &principal_points, &rotations, &translations)?;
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
#[pyo3(signature = (focal, principal_points, rotations, translations, tracks, free, anchor, inlier_px = 4.0))]
#[allow(clippy::too_many_arguments)]
fn rescale_from_tracks<'py>(
    py: Python<'py>,
    focal: PyReadonlyArray1<'py, f64>,
    principal_points: PyReadonlyArray2<'py, f64>,
    rotations: PyReadonlyArray3<'py, f64>,
    translations: PyReadonlyArray2<'py, f64>,
    tracks: PyReadonlyArray3<'py, f64>,
    free: usize,
    anchor: usize,
    inlier_px: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let cams = cameras_from_arrays(py, &focal, &principal_points, &rotations, &translations)?;
    let t = tracks.as_array();
    if t.shape()[1..] != [3, 2] {
        return Err(invalid(py, "tracks", &format!("must have shape (N, 3, 2), got {:?}", t.shape())));
    }
    if t.iter().any(|v| !v.is_finite()) {
        return Err(invalid(py, "tracks", "must be finite (every track is seen in all three views)"));
    }
    let rows: Vec<[Vector2<f64>; 3]> =
        (0..t.shape()[0]).map(|k| [0, 1, 2].map(|v| Vector2::new(t[[k, v, 0]], t[[k, v, 1]]))).collect();
    let (out_cams, fit) = run(py, || threeview::scale::rescale_from_tracks(&cams, free, anchor, &rows, inlier_px))?;
    let out = PyDict::new(py);
    let rot = Array3::from_shape_fn((3, 3, 3), |(k, i, j)| out_cams[k].rotation[(i, j)]);
    out.set_item("rotations", rot.into_pyarray(py))?;
    let tr = Array2::from_shape_fn((3, 3), |(k, i)| out_cams[k].translation[i]);
    out.set_item("translations", tr.into_pyarray(py))?;
    out.set_item("distance", fit.distance)?;
    out.set_item("previous_distance", fit.previous_distance)?;
    out.set_item("inliers", fit.inliers)?;
    out.set_item("rms_px", fit.rms_px)?;
    Ok(out)
}

/// The three cameras refined jointly on the pairwise matches (`threeview::epipolar`).
#[pyfunction]
#[pyo3(signature = (focal, principal_points, rotations, translations, p01i, p01j, p02i, p02j, p12i, p12j,
                    initial_inliers = None, tracks = None, focal_fit = "free", loss_scale_px = 1.0, inlier_px = 1.0,
                    reselections = 2, max_iterations = 50, focal_prior = None, focal_prior_log_sigma = 0.3))]
#[allow(clippy::too_many_arguments)]
fn refine_on_matches<'py>(
    py: Python<'py>,
    focal: PyReadonlyArray1<'py, f64>,
    principal_points: PyReadonlyArray2<'py, f64>,
    rotations: PyReadonlyArray3<'py, f64>,
    translations: PyReadonlyArray2<'py, f64>,
    p01i: PyReadonlyArray2<'py, f64>,
    p01j: PyReadonlyArray2<'py, f64>,
    p02i: PyReadonlyArray2<'py, f64>,
    p02j: PyReadonlyArray2<'py, f64>,
    p12i: PyReadonlyArray2<'py, f64>,
    p12j: PyReadonlyArray2<'py, f64>,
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
    use threeview::epipolar::{EpipolarOptions, FocalFit, FocalPrior};
    let cams = cameras_from_arrays(py, &focal, &principal_points, &rotations, &translations)?;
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
    let pts = [
        (points(py, &p01i, "matches01")?, points(py, &p01j, "matches01")?),
        (points(py, &p02i, "matches02")?, points(py, &p02j, "matches02")?),
        (points(py, &p12i, "matches12")?, points(py, &p12j, "matches12")?),
    ];
    let flags = initial_inliers.map(|(a, b, c)| [a, b, c].map(|f| f.as_array().to_vec()));
    let track_rows: Vec<[[f64; 2]; 3]> = match &tracks {
        None => Vec::new(),
        Some(t) => {
            let t = t.as_array();
            if t.shape()[1..] != [3, 2] {
                return Err(invalid(py, "tracks", &format!("must have shape (N, 3, 2), got {:?}", t.shape())));
            }
            (0..t.shape()[0]).map(|k| [0, 1, 2].map(|v| [t[[k, v, 0]], t[[k, v, 1]]])).collect()
        }
    };
    let fit = run(py, || {
        let views = [0, 1, 2].map(|k| PairMatches { points_i: &pts[k].0, points_j: &pts[k].1 });
        threeview::epipolar::refine_on_matches(&cams, &views, flags.as_ref(), &track_rows, &opts)
    })?;
    let out = PyDict::new(py);
    out.set_item("focal", Array1::from_iter(fit.cameras.iter().map(|c| c.focal_length)).into_pyarray(py))?;
    out.set_item("rotations", Array3::from_shape_fn((3, 3, 3), |(k, i, j)| fit.cameras[k].rotation[(i, j)]).into_pyarray(py))?;
    out.set_item("translations", Array2::from_shape_fn((3, 3), |(k, i)| fit.cameras[k].translation[i]).into_pyarray(py))?;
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

fn index_pairs(py: Python<'_>, a: &PyReadonlyArray2<'_, i64>, name: &str) -> PyResult<Vec<[usize; 2]>> {
    let v = a.as_array();
    if v.ncols() != 2 {
        return Err(invalid(py, name, &format!("must have shape (M, 2), got {:?}", v.shape())));
    }
    v.rows()
        .into_iter()
        .enumerate()
        .map(|(r, row)| {
            if row[0] < 0 || row[1] < 0 {
                Err(invalid(py, name, &format!("row {r} has a negative index")))
            } else {
                Ok([row[0] as usize, row[1] as usize])
            }
        })
        .collect()
}

/// Tracks, correction, triangulation and mirror resolution from keypoints and index matches.
#[pyfunction]
#[pyo3(signature = (focal, principal_points, rotations, translations, kp0, kp1, kp2, m01, m02, m12,
                    parallel = true, resolve_mirror = true))]
#[allow(clippy::too_many_arguments)]
fn reconstruct_points<'py>(
    py: Python<'py>,
    focal: PyReadonlyArray1<'py, f64>,
    principal_points: PyReadonlyArray2<'py, f64>,
    rotations: PyReadonlyArray3<'py, f64>,
    translations: PyReadonlyArray2<'py, f64>,
    kp0: PyReadonlyArray2<'py, f64>,
    kp1: PyReadonlyArray2<'py, f64>,
    kp2: PyReadonlyArray2<'py, f64>,
    m01: PyReadonlyArray2<'py, i64>,
    m02: PyReadonlyArray2<'py, i64>,
    m12: PyReadonlyArray2<'py, i64>,
    parallel: bool,
    resolve_mirror: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let cams = cameras_from_arrays(py, &focal, &principal_points, &rotations, &translations)?;
    let kp = [points(py, &kp0, "keypoints0")?, points(py, &kp1, "keypoints1")?, points(py, &kp2, "keypoints2")?];
    let m = [index_pairs(py, &m01, "matches01")?, index_pairs(py, &m02, "matches02")?, index_pairs(py, &m12, "matches12")?];
    let opts = threeview::points::PointOptions { parallel, resolve_mirror, uncorrected_error: true };
    let rec = run(py, || threeview::points::reconstruct_points(&cams, [&kp[0], &kp[1], &kp[2]], [&m[0], &m[1], &m[2]], &opts))?;
    reconstruction_to_dict(py, &rec)
}

/// Points, track keypoint ids (-1: not seen) and the (possibly mirrored) cameras' poses.
fn reconstruction_to_dict<'py>(py: Python<'py>, rec: &threeview::points::Reconstruction) -> PyResult<Bound<'py, PyDict>> {
    let out = points_to_dict(py, &rec.points)?;
    let n = rec.points.len();
    let ids = Array2::from_shape_fn((n, 3), |(k, v)| rec.tracks.keypoints[k][v].map_or(-1i64, |i| i as i64));
    out.set_item("keypoint_ids", ids.into_pyarray(py))?;
    out.set_item("rotations", Array3::from_shape_fn((3, 3, 3), |(k, i, j)| rec.cameras[k].rotation[(i, j)]).into_pyarray(py))?;
    out.set_item("translations", Array2::from_shape_fn((3, 3), |(k, i)| rec.cameras[k].translation[i]).into_pyarray(py))?;
    out.set_item("mirrored", rec.mirrored)?;
    out.set_item("inconsistent_tracks", rec.tracks.inconsistent)?;
    out.set_item("duplicate_matches", rec.tracks.duplicates)?;
    Ok(out)
}

/// Maximum-likelihood F of inlier matches (EFNS); see `threeview.fundamental_optimal`.
#[pyfunction]
fn fundamental_optimal<'py>(
    py: Python<'py>,
    points_i: PyReadonlyArray2<'py, f64>,
    points_j: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let pi = points(py, &points_i, "points_i")?;
    let pj = points(py, &points_j, "points_j")?;
    let r = run(py, || threeview::fundamental::optimal_fundamental(&pi, &pj, &Default::default()))?;
    let out = PyDict::new(py);
    out.set_item("F", mat_to_py(py, &r.f))?;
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
fn find_fundamental<'py>(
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
        Some(pp) => {
            let pps = vec2(py, &pp, "principal_points")?;
            if pps.len() != 2 {
                return Err(invalid(py, "principal_points", "must have shape (2, 2)"));
            }
            Some(threeview::robust::RealFocalCheck { principal_points: [pps[0], pps[1]], f0 })
        }
        None => None,
    };
    let opts = threeview::robust::RansacOptions { threshold, confidence, max_iterations, seed, real_focal_check: check, refine };
    let r = run(py, || threeview::robust::find_fundamental(&pi, &pj, &opts))?;
    let out = PyDict::new(py);
    out.set_item("F", mat_to_py(py, &r.f))?;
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

fn paper_params(py: Python<'_>, d: &Bound<'_, PyDict>) -> PyResult<threeview::simulate::PaperSceneParams> {
    let mut p = threeview::simulate::PaperSceneParams::default();
    for (k, v) in d.iter() {
        let key: String = k.extract()?;
        match key.as_str() {
            "image_size" => p.image_size = v.extract()?,
            "focal_lengths" => p.focal_lengths = v.extract()?,
            "grid" => p.grid = v.extract()?,
            "curvature" => p.curvature = v.extract()?,
            "distance" => p.distance = v.extract()?,
            "baseline_angle" => p.baseline_angle = v.extract()?,
            "elevation" => p.elevation = v.extract()?,
            "fixation_offset" => p.fixation_offset = v.extract()?,
            "fixation_depth" => p.fixation_depth = v.extract()?,
            "camera1_aim_offset" => p.camera1_aim_offset = v.extract()?,
            other => return Err(invalid(py, "scene", &format!("unknown parameter '{other}'"))),
        }
    }
    Ok(p)
}

fn scene_to_dict<'py>(py: Python<'py>, scene: &threeview::simulate::Scene) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    let c = &scene.cameras;
    out.set_item("focal_lengths", (c[0].focal_length, c[1].focal_length, c[2].focal_length))?;
    out.set_item("rotations", Array3::from_shape_fn((3, 3, 3), |(k, i, j)| c[k].rotation[(i, j)]).into_pyarray(py))?;
    out.set_item("translations", Array2::from_shape_fn((3, 3), |(k, i)| c[k].translation[i]).into_pyarray(py))?;
    out.set_item("principal_points", Array2::from_shape_fn((3, 2), |(k, i)| c[k].principal_point[i]).into_pyarray(py))?;
    let n = scene.points.len();
    out.set_item("points", Array2::from_shape_fn((n, 3), |(k, i)| scene.points[k][i]).into_pyarray(py))?;
    out.set_item("image_size", scene.image_size)?;
    let fixation = [(0, 1), (0, 2), (1, 2)].map(|(i, j)| scene.fixation_distance_px(i, j));
    out.set_item("fixation_distance_px", fixation.to_vec())?;
    out.set_item("footprints", [0, 1, 2].map(|i| scene.footprint(i).to_vec()).to_vec())?;
    Ok(out)
}

/// The paper's simulated scene (Sec. 10, Fig. 7).
#[pyfunction]
fn paper_scene<'py>(py: Python<'py>, params: Bound<'py, PyDict>) -> PyResult<Bound<'py, PyDict>> {
    let p = paper_params(py, &params)?;
    scene_to_dict(py, &threeview::simulate::paper_scene(&p))
}

/// Trials of `paper_trials` between two checks for Ctrl-C: about 0.2 s on 2 cores, so that an
/// interrupt stops a long call promptly (signals reach Python only when it holds the GIL).
const TRIALS_PER_SIGNAL_CHECK: usize = 256;

/// Monte Carlo trials of the paper's experiment at one noise level (parallel, GIL released).
#[pyfunction]
#[pyo3(signature = (params, sigma, trials, seed, keep, f0, parallel = true))]
#[allow(clippy::too_many_arguments)]
fn paper_trials<'py>(
    py: Python<'py>,
    params: Bound<'py, PyDict>,
    sigma: f64,
    trials: usize,
    seed: u64,
    keep: usize,
    f0: f64,
    parallel: bool,
) -> PyResult<Bound<'py, PyDict>> {
    if !(sigma >= 0.0 && sigma.is_finite()) {
        return Err(invalid(py, "sigma", &format!("{sigma} is not a non-negative number")));
    }
    let p = paper_params(py, &params)?;
    let scene = threeview::simulate::paper_scene(&p);
    // Runs of TRIALS_PER_SIGNAL_CHECK trials, with a check for Ctrl-C between them. Trial t has
    // the seed seed + t and keeps its matches when t < keep however the trials are split.
    let mut res = Vec::with_capacity(trials);
    while res.len() < trials {
        let start = res.len();
        let n = TRIALS_PER_SIGNAL_CHECK.min(trials - start);
        let (seed, keep) = (seed.wrapping_add(start as u64), keep.saturating_sub(start));
        res.extend(run(py, || Ok(threeview::monte_carlo::run(&scene, sigma, f0, n, seed, keep, parallel)))?);
        py.check_signals()?;
    }
    let t = res.len();
    let out = PyDict::new(py);
    let grab = |f: &dyn Fn(&threeview::monte_carlo::MethodErrors) -> [f64; 3]| {
        Array3::from_shape_fn((t, threeview::monte_carlo::METHODS.len(), 3), |(a, m, k)| f(&res[a].methods[m])[k])
    };
    out.set_item("focal", grab(&|m| m.focal).into_pyarray(py))?;
    out.set_item("translation", grab(&|m| m.translation).into_pyarray(py))?;
    out.set_item("rotation", grab(&|m| m.rotation).into_pyarray(py))?;
    out.set_item("methods", threeview::monte_carlo::METHODS.to_vec())?;
    out.set_item("failed", Array2::from_shape_fn((t, threeview::monte_carlo::METHODS.len()), |(a, m)| res[a].methods[m].failed).into_pyarray(py))?;
    let fs = numpy::ndarray::Array4::from_shape_fn((t, 3, 3, 3), |(a, k, i, j)| res[a].fundamentals[k].map_or(f64::NAN, |f| f[(i, j)]));
    out.set_item("fundamentals", fs.into_pyarray(py))?;
    let kept = pyo3::types::PyList::empty(py);
    for tr in res.iter().take(keep) {
        if let Some(m) = &tr.matches {
            let pairs = pyo3::types::PyList::empty(py);
            for (a, b) in m {
                let pa = Array2::from_shape_fn((a.len(), 2), |(r, c)| a[r][c]).into_pyarray(py);
                let pb = Array2::from_shape_fn((b.len(), 2), |(r, c)| b[r][c]).into_pyarray(py);
                pairs.append((pa, pb))?;
            }
            kept.append(pairs)?;
        }
    }
    out.set_item("matches", kept)?;
    out.set_item("scene", scene_to_dict(py, &scene)?)?;
    Ok(out)
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(decompose, m)?)?;
    m.add_function(wrap_pyfunction!(two_view, m)?)?;
    m.add_function(wrap_pyfunction!(two_view_focal_lengths, m)?)?;
    m.add_function(wrap_pyfunction!(fundamental_8point, m)?)?;
    m.add_function(wrap_pyfunction!(fundamental_optimal, m)?)?;
    m.add_function(wrap_pyfunction!(find_fundamental, m)?)?;
    m.add_function(wrap_pyfunction!(paper_scene, m)?)?;
    m.add_function(wrap_pyfunction!(paper_trials, m)?)?;
    m.add_function(wrap_pyfunction!(correct_and_triangulate, m)?)?;
    m.add_function(wrap_pyfunction!(reconstruct_points, m)?)?;
    m.add_function(wrap_pyfunction!(rescale_from_tracks, m)?)?;
    m.add_function(wrap_pyfunction!(refine_on_matches, m)?)?;
    m.add_function(wrap_pyfunction!(init::initialise, m)?)?;
    m.add_function(wrap_pyfunction!(init::init_options, m)?)?;
    m.add_function(wrap_pyfunction!(init::transfer_matches, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
