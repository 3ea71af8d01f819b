//! The one place of conversions: numpy arrays and option strings -> nalgebra and core types,
//! core results -> numpy arrays and the NamedTuples of the Python package, `threeview::Error`
//! and panics -> the exception classes of `threeview.errors`.

use std::panic::{catch_unwind, AssertUnwindSafe};

use nalgebra::{Matrix3, Vector2, Vector3};
use numpy::ndarray::{Array2, Array3, ArrayView2};
use numpy::{IntoPyArray, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use pyo3::types::{PyDict, PyTuple};
use pyo3::{BoundObject, IntoPyObjectExt};
use threeview::motion::SignRule;
use threeview::{Camera, Error, FocalMode, PairPixels};

/// Names of the three pairs' match arguments, in the order of `threeview::PAIRS`.
const MATCHES: [&str; 3] = ["matches01", "matches02", "matches12"];
const KEYPOINTS: [&str; 3] = ["keypoints0", "keypoints1", "keypoints2"];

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

pub(crate) fn invalid(py: Python<'_>, argument: &str, problem: &str) -> PyErr {
    to_py_err(py, Error::InvalidInput { argument: argument.into(), problem: problem.into() })
}

/// A count or index from Python: a negative value is an InvalidInputError, not an OverflowError.
pub(crate) fn non_negative(py: Python<'_>, v: i64, name: &str) -> PyResult<usize> {
    usize::try_from(v).map_err(|_| invalid(py, name, &format!("{v} is negative")))
}

/// Runs `f` without the GIL, turning a panic into `threeview.errors.InternalError`.
pub(crate) fn run<T: Send>(py: Python<'_>, f: impl FnOnce() -> threeview::Result<T> + Send) -> PyResult<T> {
    match py.allow_threads(|| catch_unwind(AssertUnwindSafe(f))) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(to_py_err(py, e)),
        Err(_) => Err(py_error(py, "InternalError", "internal error in the threeview core (a bug: please report it)", &[])),
    }
}

/// One argument per image or per pair, a Python tuple of three.
pub(crate) type Three<T> = (T, T, T);

pub(crate) fn refs<T>(t: &Three<T>) -> [&T; 3] {
    [&t.0, &t.1, &t.2]
}

/// `f` applied to each of three arguments with its index, stopping at the first error.
pub(crate) fn each<A, T>(items: [A; 3], mut f: impl FnMut(A, usize) -> PyResult<T>) -> PyResult<[T; 3]> {
    let [a, b, c] = items;
    Ok([f(a, 0)?, f(b, 1)?, f(c, 2)?])
}

/// A 2-D float64 numpy array that a conversion reads (and copies) while holding the GIL.
pub(crate) trait View2 {
    fn view(&self) -> ArrayView2<'_, f64>;
}

impl View2 for PyReadonlyArray2<'_, f64> {
    fn view(&self) -> ArrayView2<'_, f64> {
        self.as_array()
    }
}

/// An argument of the hot `decompose` call taken without numpy's borrow tracking (about 0.3 us
/// per array, 10 arrays a call): it is only read, and copied into Rust values before the GIL is
/// released, so no Python code can change it meanwhile and no Rust code holds a mutable view.
pub(crate) struct Copied<'py>(pub(crate) Bound<'py, PyArray2<f64>>);

impl View2 for Copied<'_> {
    fn view(&self) -> ArrayView2<'_, f64> {
        // SAFETY: see the type's comment: read under the GIL, never aliased mutably from Rust.
        unsafe { self.0.as_array() }
    }
}

pub(crate) fn matrix3(py: Python<'_>, a: &impl View2, name: &str) -> PyResult<Matrix3<f64>> {
    let v = a.view();
    if v.shape() != [3, 3] {
        return Err(invalid(py, name, &format!("must have shape (3, 3), got {:?}", v.shape())));
    }
    Ok(Matrix3::from_fn(|i, j| v[[i, j]]))
}

/// The three fundamental matrices F01, F02, F12.
pub(crate) fn fundamentals(py: Python<'_>, f: [&impl View2; 3]) -> PyResult<[Matrix3<f64>; 3]> {
    each(f, |a, k| matrix3(py, a, ["F01", "F02", "F12"][k]))
}

pub(crate) fn points(py: Python<'_>, a: &impl View2, name: &str) -> PyResult<Vec<[f64; 2]>> {
    let v = a.view();
    if v.ncols() != 2 {
        return Err(invalid(py, name, &format!("must have shape (N, 2), got {:?}", v.shape())));
    }
    Ok(match v.as_slice() {
        Some(s) => s.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
        None => v.rows().into_iter().map(|r| [r[0], r[1]]).collect(),
    })
}

/// The three images' keypoints (N, 2).
pub(crate) fn keypoints(py: Python<'_>, kp: [&impl View2; 3]) -> PyResult<[Vec<[f64; 2]>; 3]> {
    each(kp, |a, k| points(py, a, KEYPOINTS[k]))
}

/// Each pair's matched points in its two images, pairs in the order of `threeview::PAIRS`.
pub(crate) fn pair_points<V: View2>(py: Python<'_>, pairs: [(&V, &V); 3]) -> PyResult<[PairPixels; 3]> {
    each(pairs, |(i, j), k| Ok((points(py, i, MATCHES[k])?, points(py, j, MATCHES[k])?)))
}

/// The principal points of `N` views, the rows of an (N, 2) array.
pub(crate) fn principal_points<const N: usize>(py: Python<'_>, a: &impl View2) -> PyResult<[Vector2<f64>; N]> {
    let rows = points(py, a, "principal_points")?;
    let rows: [[f64; 2]; N] =
        rows.try_into().map_err(|_| invalid(py, "principal_points", &format!("must have shape ({N}, 2)")))?;
    Ok(rows.map(|[x, y]| Vector2::new(x, y)))
}

/// Keypoint index pairs (M, 2), every index non-negative.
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

/// The three pairs' index matches, named `{prefix}01`, `{prefix}02`, `{prefix}12`.
pub(crate) fn pair_index_pairs(py: Python<'_>, m: [&PyReadonlyArray2<'_, i64>; 3], prefix: &str) -> PyResult<[Vec<[usize; 2]>; 3]> {
    each(m, |a, k| {
        let (i, j) = threeview::PAIRS[k];
        index_pairs(py, a, &format!("{prefix}{i}{j}"))
    })
}

/// Three pairs' keypoint index pairs as a tuple of (K, 2) int64 arrays.
pub(crate) fn index_pairs_to_py<'py>(py: Python<'py>, pairs: &[Vec<[usize; 2]>; 3]) -> PyResult<Bound<'py, PyTuple>> {
    let arrays: Vec<Bound<'py, PyAny>> =
        pairs.iter().map(|p| Array2::from_shape_fn((p.len(), 2), |(r, k)| p[r][k] as i64).into_pyarray(py).into_any()).collect();
    PyTuple::new(py, arrays)
}

/// Three-view tracks (N, 3, 2): each track's pixel in views 0, 1, 2.
pub(crate) fn tracks(py: Python<'_>, a: &PyReadonlyArray3<'_, f64>) -> PyResult<Vec<[[f64; 2]; 3]>> {
    let t = a.as_array();
    if t.shape()[1..] != [3, 2] {
        return Err(invalid(py, "tracks", &format!("must have shape (N, 3, 2), got {:?}", t.shape())));
    }
    Ok((0..t.shape()[0]).map(|k| [0, 1, 2].map(|v| [t[[k, v, 0]], t[[k, v, 1]]])).collect())
}

/// Three cameras as the tuple `threeview.points._camera_arrays` makes: focal lengths (3,),
/// principal points (3, 2), rotations (3, 3, 3), translations (3, 3).
#[derive(FromPyObject)]
pub(crate) struct CameraArrays<'py>(PyReadonlyArray1<'py, f64>, PyReadonlyArray2<'py, f64>, PyReadonlyArray3<'py, f64>, PyReadonlyArray2<'py, f64>);

impl CameraArrays<'_> {
    pub(crate) fn cameras(&self, py: Python<'_>) -> PyResult<[Camera; 3]> {
        let (f, p, r, t) = (self.0.as_array(), self.1.as_array(), self.2.as_array(), self.3.as_array());
        if f.shape() != [3] || p.shape() != [3, 2] || r.shape() != [3, 3, 3] || t.shape() != [3, 3] {
            return Err(invalid(py, "cameras", "need focal (3,), principal points (3, 2), R (3, 3, 3), t (3, 3)"));
        }
        Ok([0, 1, 2].map(|k| Camera {
            focal_length: f[k],
            principal_point: Vector2::new(p[[k, 0]], p[[k, 1]]),
            rotation: Matrix3::from_fn(|i, j| r[[k, i, j]]),
            translation: Vector3::new(t[[k, 0]], t[[k, 1]], t[[k, 2]]),
        }))
    }
}

/// The three cameras' rotations (3, 3, 3) and translations (3, 3).
pub(crate) fn poses_to_py<'py>(py: Python<'py>, cams: &[Camera; 3]) -> (Bound<'py, PyArray3<f64>>, Bound<'py, PyArray2<f64>>) {
    let rotations = Array3::from_shape_fn((3, 3, 3), |(k, i, j)| cams[k].rotation[(i, j)]).into_pyarray(py);
    let translations = Array2::from_shape_fn((3, 3), |(k, i)| cams[k].translation[i]).into_pyarray(py);
    (rotations, translations)
}

/// Sets `rotations` and `translations` of a result dict.
pub(crate) fn set_poses(out: &Bound<'_, PyDict>, cams: &[Camera; 3]) -> PyResult<()> {
    let (rotations, translations) = poses_to_py(out.py(), cams);
    out.set_item("rotations", rotations)?;
    out.set_item("translations", translations)
}

pub(crate) fn matrix3_to_py<'py>(py: Python<'py>, m: &Matrix3<f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((3, 3), |(i, j)| m[(i, j)]).into_pyarray(py)
}

/// `focal_mode` of the Python API, unless the focal lengths are known.
pub(crate) fn focal_mode(py: Python<'_>, mode: &str, known: Option<(f64, f64, f64)>) -> PyResult<FocalMode> {
    match (known, mode) {
        (Some((a, b, c)), _) => Ok(FocalMode::Known([a, b, c])),
        (None, "free") => Ok(FocalMode::Free),
        (None, "equal" | "equal-minimise") => Ok(FocalMode::EqualMinimise),
        (None, "equal-project") => Ok(FocalMode::EqualProject),
        _ => Err(invalid(py, "focal_mode", &format!("'{mode}' is not one of 'free', 'equal', 'equal-project'"))),
    }
}

pub(crate) fn sign_rule(py: Python<'_>, s: &str) -> PyResult<SignRule> {
    match s {
        "cheirality" => Ok(SignRule::Cheirality),
        "paper" => Ok(SignRule::Paper),
        _ => Err(invalid(py, "sign_rule", &format!("'{s}' is not one of 'cheirality', 'paper'"))),
    }
}

/// A class of the Python package, looked up once into `cell`.
pub(crate) fn python_class<'a>(py: Python<'_>, cell: &'a GILOnceCell<Py<PyAny>>, module: &str, name: &str) -> PyResult<&'a Py<PyAny>> {
    cell.get_or_try_init(py, || Ok(py.import(module)?.getattr(name)?.unbind()))
}

static TUPLE_NEW: GILOnceCell<Py<PyAny>> = GILOnceCell::new();

/// The NamedTuple `class` of its fields in order, built by `tuple.__new__` in C as the class's
/// `_make` does, without its Python-level `__new__` (~0.5 us per object). Results are built
/// as those objects here, not as dicts for Python to re-wrap (issue 20: the dicts and their
/// re-wrapping were half of the Python call's overhead).
pub(crate) fn named_tuple<'py>(py: Python<'py>, class: &Py<PyAny>, fields: impl IntoPyObject<'py, Target = PyTuple>) -> PyResult<Bound<'py, PyAny>> {
    let tuple_new = TUPLE_NEW.get_or_try_init(py, || Ok::<_, PyErr>(py.get_type::<PyTuple>().getattr("__new__")?.unbind()))?;
    let fields = fields.into_pyobject(py).map_err(Into::into)?.into_bound();
    tuple_new.bind(py).call1((class.bind(py), fields))
}
