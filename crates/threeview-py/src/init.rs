//! Binding of the robust initialiser (`threeview::init`): arrays in, the result objects of
//! `threeview.cameras` / `threeview.initialiser` out.

use super::{index_pairs, invalid, matrix3, parse_focal_mode, points, reconstruction_to_dict, run, three_view_result, vec2};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use pyo3::types::{PyDict, PyTuple};
use threeview::init::{Candidate, Descriptors, InitInput, InitMode, InitOptions};
use threeview::{FocalMode, ImageGeometry};

static CANDIDATE: GILOnceCell<(Py<PyAny>, Py<PyAny>)> = GILOnceCell::new();

/// `threeview.initialiser.Candidate` built as its `_make` does.
fn candidate<'py>(py: Python<'py>, c: &Candidate, chosen: bool) -> PyResult<Bound<'py, PyAny>> {
    let (class, tuple_new) = CANDIDATE.get_or_try_init(py, || -> PyResult<_> {
        let class = py.import("threeview.initialiser")?.getattr("Candidate")?.unbind();
        Ok((class, py.get_type::<PyTuple>().getattr("__new__")?.unbind()))
    })?;
    let inliers = match &c.inlier_matches {
        None => py.None().into_bound(py),
        Some(m) => {
            index_pairs_per_pair(py, m)?.into_any()
        }
    };
    let fields = (
        c.label.as_str(),
        c.score,
        c.focal_lengths.map(|f| (f[0], f[1], f[2])),
        c.failure.as_deref(),
        inliers,
        c.focal_std.map(|f| (f[0], f[1], f[2])),
        c.cost,
        chosen,
    );
    tuple_new.bind(py).call1((class.bind(py), fields.into_pyobject(py)?))
}

/// Three pairs' keypoint index pairs as a tuple of (K, 2) int64 arrays.
fn index_pairs_per_pair<'py>(py: Python<'py>, pairs: &[Vec<[usize; 2]>; 3]) -> PyResult<Bound<'py, PyTuple>> {
    let arrays: Vec<Bound<'py, PyAny>> =
        pairs.iter().map(|p| Array2::from_shape_fn((p.len(), 2), |(r, k)| p[r][k] as i64).into_pyarray(py).into_any()).collect();
    PyTuple::new(py, arrays)
}

fn descriptors_of<'a>(py: Python<'_>, d: &'a PyReadonlyArray2<'_, f32>, n: usize, name: &str) -> PyResult<Descriptors<'a>> {
    let dim = d.as_array().ncols();
    let data = d.as_slice().map_err(|_| invalid(py, name, "must be a C-contiguous float32 array"))?;
    if d.as_array().nrows() != n {
        return Err(invalid(py, name, &format!("need one row per keypoint ({n}), got {}", d.as_array().nrows())));
    }
    Ok(Descriptors { data, dim })
}

type Three<T> = (T, T, T);

/// The robust three-view initialiser; see `threeview.initialiser.initialise`.
#[pyfunction]
#[pyo3(signature = (f01, f02, f12, kp0, kp1, kp2, in01, in02, in12, principal_points, f0, matches = None, descriptors = None,
                    focal_mode = "free", known_focal = None, focal_prior = None, mode = "robust", refine = true, inlier_px = 1.0))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn initialise<'py>(
    py: Python<'py>,
    f01: PyReadonlyArray2<'py, f64>,
    f02: PyReadonlyArray2<'py, f64>,
    f12: PyReadonlyArray2<'py, f64>,
    kp0: PyReadonlyArray2<'py, f64>,
    kp1: PyReadonlyArray2<'py, f64>,
    kp2: PyReadonlyArray2<'py, f64>,
    in01: PyReadonlyArray2<'py, i64>,
    in02: PyReadonlyArray2<'py, i64>,
    in12: PyReadonlyArray2<'py, i64>,
    principal_points: PyReadonlyArray2<'py, f64>,
    f0: f64,
    matches: Option<Three<PyReadonlyArray2<'py, i64>>>,
    descriptors: Option<Three<PyReadonlyArray2<'py, f32>>>,
    focal_mode: &str,
    known_focal: Option<(f64, f64, f64)>,
    focal_prior: Option<(f64, f64, f64)>,
    mode: &str,
    refine: bool,
    inlier_px: f64,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyDict>, Vec<Bound<'py, PyAny>>)> {
    let f = [matrix3(py, &f01, "F01")?, matrix3(py, &f02, "F02")?, matrix3(py, &f12, "F12")?];
    let kp = [points(py, &kp0, "keypoints0")?, points(py, &kp1, "keypoints1")?, points(py, &kp2, "keypoints2")?];
    let inl = [index_pairs(py, &in01, "inlier_matches01")?, index_pairs(py, &in02, "inlier_matches02")?, index_pairs(py, &in12, "inlier_matches12")?];
    let all = match &matches {
        Some((a, b, c)) => Some([index_pairs(py, a, "matches01")?, index_pairs(py, b, "matches02")?, index_pairs(py, c, "matches12")?]),
        None => None,
    };
    let desc = match &descriptors {
        Some((a, b, c)) => Some([
            descriptors_of(py, a, kp[0].len(), "descriptors0")?,
            descriptors_of(py, b, kp[1].len(), "descriptors1")?,
            descriptors_of(py, c, kp[2].len(), "descriptors2")?,
        ]),
        None => None,
    };
    let pps = vec2(py, &principal_points, "principal_points")?;
    if pps.len() != 3 {
        return Err(invalid(py, "principal_points", "must have shape (3, 2)"));
    }
    let focal_mode = match known_focal {
        Some((a, b, c)) => FocalMode::Known([a, b, c]),
        None => parse_focal_mode(py, focal_mode)?,
    };
    let mode = match mode {
        "robust" => InitMode::Robust,
        "paper" => InitMode::Paper,
        _ => return Err(invalid(py, "mode", &format!("'{mode}' is not one of 'robust', 'paper'"))),
    };
    let opts = InitOptions { mode, refine, inlier_px, ..InitOptions::default() };
    let input = InitInput {
        fundamentals: [&f[0], &f[1], &f[2]],
        keypoints: [&kp[0], &kp[1], &kp[2]],
        inlier_matches: [&inl[0], &inl[1], &inl[2]],
        matches: all.as_ref().map(|m| [&m[0][..], &m[1][..], &m[2][..]]),
        descriptors: desc,
        geometry: ImageGeometry { principal_points: [pps[0], pps[1], pps[2]], f0 },
        focal_mode,
        focal_prior: focal_prior.map(|(a, b, c)| [a, b, c]),
    };
    let init = run(py, || threeview::init::initialise(&input, &opts))?;
    // The returned cameras carry the initialiser's one verdict as their warnings.
    let cameras = three_view_result(py, &init.cameras, principal_points.as_any(), init.verdict.reasons.clone(), init.verdict.reliable)?;
    let cloud = reconstruction_to_dict(py, &init.reconstruction)?;
    let candidates = init.candidates.iter().enumerate().map(|(k, c)| candidate(py, c, Some(k) == init.chosen)).collect::<PyResult<Vec<_>>>()?;
    Ok((cameras, cloud, candidates))
}

/// The initialiser's default constants (`threeview::init::InitOptions`), for documentation and tests.
#[pyfunction]
pub(crate) fn init_options(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let o = InitOptions::default();
    let d = PyDict::new(py);
    d.set_item("candidate_weights", o.candidate_weights.to_vec())?;
    d.set_item("dropped_motion_weight", o.dropped_motion_weight)?;
    d.set_item("rescaled_camera", o.rescaled_camera.to_vec())?;
    d.set_item("score_truncation_px", o.score_truncation_px)?;
    d.set_item("focal_sweep", o.focal_sweep)?;
    d.set_item("sweep_score", o.sweep_score)?;
    d.set_item("chained_focal_sets", o.chained_focal_sets)?;
    d.set_item("refined_candidates", o.refined_candidates)?;
    d.set_item("focal_starts", o.focal_starts)?;
    d.set_item("focal_prior_log_sigma", o.focal_prior_log_sigma)?;
    d.set_item("transfer_radius", threeview::init::transfer::TRANSFER_RADIUS)?;
    d.set_item("transfer_ratio", threeview::init::transfer::TRANSFER_RATIO)?;
    d.set_item("transfer_distance_percentile", threeview::init::transfer::TRANSFER_DISTANCE_PERCENTILE)?;
    let v = o.verdict;
    d.set_item("reliable_score", v.reliable_score)?;
    d.set_item("min_tracks", v.min_tracks)?;
    d.set_item("track_outlier_px", v.track_outlier_px)?;
    d.set_item("track_disagreement", v.track_disagreement)?;
    d.set_item("focal_std", v.focal_std)?;
    d.set_item("pair_kept", v.pair_kept)?;
    d.set_item("equally_good", v.equally_good)?;
    d.set_item("focal_ambiguity", v.focal_ambiguity)?;
    d.set_item("focal_range", v.focal_range)?;
    Ok(d)
}

/// Transfer matching of the core initialiser; see `threeview.matching.transfer_matches`.
#[pyfunction]
#[pyo3(signature = (focal, principal_points, rotations, translations, kp0, kp1, kp2, d0, d1, d2, m01, m02, m12, inlier_px))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn transfer_matches<'py>(
    py: Python<'py>,
    focal: numpy::PyReadonlyArray1<'py, f64>,
    principal_points: PyReadonlyArray2<'py, f64>,
    rotations: numpy::PyReadonlyArray3<'py, f64>,
    translations: PyReadonlyArray2<'py, f64>,
    kp0: PyReadonlyArray2<'py, f64>,
    kp1: PyReadonlyArray2<'py, f64>,
    kp2: PyReadonlyArray2<'py, f64>,
    d0: PyReadonlyArray2<'py, f32>,
    d1: PyReadonlyArray2<'py, f32>,
    d2: PyReadonlyArray2<'py, f32>,
    m01: PyReadonlyArray2<'py, i64>,
    m02: PyReadonlyArray2<'py, i64>,
    m12: PyReadonlyArray2<'py, i64>,
    inlier_px: f64,
) -> PyResult<Bound<'py, PyTuple>> {
    let cams = super::cameras_from_arrays(py, &focal, &principal_points, &rotations, &translations)?;
    let kp = [points(py, &kp0, "keypoints0")?, points(py, &kp1, "keypoints1")?, points(py, &kp2, "keypoints2")?];
    let desc = [descriptors_of(py, &d0, kp[0].len(), "descriptors0")?, descriptors_of(py, &d1, kp[1].len(), "descriptors1")?, descriptors_of(py, &d2, kp[2].len(), "descriptors2")?];
    if desc.iter().any(|d| d.dim != desc[0].dim) {
        return Err(invalid(py, "descriptors", "the three images' descriptors differ in length"));
    }
    let m = [index_pairs(py, &m01, "matches01")?, index_pairs(py, &m02, "matches02")?, index_pairs(py, &m12, "matches12")?];
    for (k, (i, j)) in threeview::PAIRS.iter().enumerate() {
        if m[k].iter().any(|r| r[0] >= kp[*i].len() || r[1] >= kp[*j].len()) {
            return Err(invalid(py, &format!("matches{i}{j}"), "refers to a keypoint beyond the keypoints given"));
        }
    }
    let added = run(py, || threeview::init::transfer::transfer_matches(&cams, &[&kp[0], &kp[1], &kp[2]], &desc, &[&m[0], &m[1], &m[2]], inlier_px))?;
    index_pairs_per_pair(py, &added)
}
