//! Binding of the robust initialiser (`threeview::init`): arrays in, the result objects of
//! `threeview.cameras` / `threeview.initialiser` out.

use numpy::PyReadonlyArray2;
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use pyo3::types::{PyDict, PyTuple};
use threeview::init::{Candidate, Descriptors, InitInput, InitMode, InitOptions};
use threeview::ImageGeometry;

use crate::convert::{
    self, refs, CameraArrays, Three, index_pairs_to_py, invalid, named_tuple, pair_index_pairs, python_class, run,
};
use crate::points::reconstruction_to_dict;
use crate::three_view::three_view_result;

static CANDIDATE: GILOnceCell<Py<PyAny>> = GILOnceCell::new();

/// `threeview.initialiser.Candidate` of a core candidate.
fn candidate<'py>(py: Python<'py>, c: &Candidate, chosen: bool) -> PyResult<Bound<'py, PyAny>> {
    let inliers = match &c.inlier_matches {
        None => py.None().into_bound(py),
        Some(m) => index_pairs_to_py(py, m)?.into_any(),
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
    named_tuple(py, python_class(py, &CANDIDATE, "threeview.initialiser", "Candidate")?, fields)
}

fn descriptors_of<'a>(py: Python<'_>, d: &'a PyReadonlyArray2<'_, f32>, n: usize, name: &str) -> PyResult<Descriptors<'a>> {
    let dim = d.as_array().ncols();
    let data = d.as_slice().map_err(|_| invalid(py, name, "must be a C-contiguous float32 array"))?;
    if d.as_array().nrows() != n {
        return Err(invalid(py, name, &format!("need one row per keypoint ({n}), got {}", d.as_array().nrows())));
    }
    Ok(Descriptors { data, dim })
}

/// The three images' descriptors, one row per keypoint.
fn descriptors<'a>(py: Python<'_>, d: [&'a PyReadonlyArray2<'_, f32>; 3], kp: &[Vec<[f64; 2]>; 3]) -> PyResult<[Descriptors<'a>; 3]> {
    convert::each(d, |a, k| descriptors_of(py, a, kp[k].len(), ["descriptors0", "descriptors1", "descriptors2"][k]))
}

/// The chosen cameras (`ThreeViewResult`), the point cloud's dict and the candidates.
type Initialised<'py> = (Bound<'py, PyAny>, Bound<'py, PyDict>, Vec<Bound<'py, PyAny>>);

/// The robust three-view initialiser; see `threeview.initialiser.initialise`.
#[pyfunction]
#[pyo3(signature = (fundamentals, keypoints, inlier_matches, principal_points, f0, matches = None, descriptors = None,
                    focal_mode = "free", known_focal = None, focal_prior = None, mode = "robust", refine = true, inlier_px = 1.0))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn initialise<'py>(
    py: Python<'py>,
    fundamentals: Three<PyReadonlyArray2<'py, f64>>,
    keypoints: Three<PyReadonlyArray2<'py, f64>>,
    inlier_matches: Three<PyReadonlyArray2<'py, i64>>,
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
) -> PyResult<Initialised<'py>> {
    let f = convert::fundamentals(py, refs(&fundamentals))?;
    let kp = convert::keypoints(py, refs(&keypoints))?;
    let inl = pair_index_pairs(py, refs(&inlier_matches), "inlier_matches")?;
    let all = match &matches {
        Some(m) => Some(pair_index_pairs(py, refs(m), "matches")?),
        None => None,
    };
    let desc = match &descriptors {
        Some(d) => Some(self::descriptors(py, refs(d), &kp)?),
        None => None,
    };
    let pps = convert::principal_points(py, &principal_points)?;
    let focal_mode = convert::focal_mode(py, focal_mode, known_focal)?;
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
        geometry: ImageGeometry { principal_points: pps, f0 },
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
    d.set_item("collinear_angle_deg", threeview::reliability::COLLINEAR_ANGLE_WARNING_DEG)?;
    Ok(d)
}

/// Transfer matching of the core initialiser; see `threeview.matching.transfer_matches`.
#[pyfunction]
#[pyo3(signature = (cameras, keypoints, descriptors, matches, inlier_px))]
pub(crate) fn transfer_matches<'py>(
    py: Python<'py>,
    cameras: CameraArrays<'py>,
    keypoints: Three<PyReadonlyArray2<'py, f64>>,
    descriptors: Three<PyReadonlyArray2<'py, f32>>,
    matches: Three<PyReadonlyArray2<'py, i64>>,
    inlier_px: f64,
) -> PyResult<Bound<'py, PyTuple>> {
    let cams = cameras.cameras(py)?;
    let kp = convert::keypoints(py, refs(&keypoints))?;
    let desc = self::descriptors(py, refs(&descriptors), &kp)?;
    if desc.iter().any(|d| d.dim != desc[0].dim) {
        return Err(invalid(py, "descriptors", "the three images' descriptors differ in length"));
    }
    let m = pair_index_pairs(py, refs(&matches), "matches")?;
    for (k, (i, j)) in threeview::PAIRS.iter().enumerate() {
        if m[k].iter().any(|r| r[0] >= kp[*i].len() || r[1] >= kp[*j].len()) {
            return Err(invalid(py, &format!("matches{i}{j}"), "refers to a keypoint beyond the keypoints given"));
        }
    }
    let added = run(py, || threeview::init::transfer::transfer_matches(&cams, &[&kp[0], &kp[1], &kp[2]], &desc, &[&m[0], &m[1], &m[2]], inlier_px))?;
    index_pairs_to_py(py, &added)
}
