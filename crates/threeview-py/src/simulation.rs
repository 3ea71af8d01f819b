//! Binding of the synthetic scenes and the paper's Monte Carlo experiment
//! (`threeview::simulate`, `threeview::monte_carlo`).

use numpy::ndarray::{Array2, Array3};
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{invalid, run, set_poses};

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
    set_poses(&out, c)?;
    out.set_item("principal_points", Array2::from_shape_fn((3, 2), |(k, i)| c[k].principal_point[i]).into_pyarray(py))?;
    let n = scene.points.len();
    out.set_item("points", Array2::from_shape_fn((n, 3), |(k, i)| scene.points[k][i]).into_pyarray(py))?;
    out.set_item("image_size", scene.image_size)?;
    let fixation = threeview::PAIRS.map(|(i, j)| scene.fixation_distance_px(i, j));
    out.set_item("fixation_distance_px", fixation.to_vec())?;
    out.set_item("footprints", [0, 1, 2].map(|i| scene.footprint(i).to_vec()).to_vec())?;
    Ok(out)
}

/// The paper's simulated scene (Sec. 10, Fig. 7).
#[pyfunction]
pub(crate) fn paper_scene<'py>(py: Python<'py>, params: Bound<'py, PyDict>) -> PyResult<Bound<'py, PyDict>> {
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
pub(crate) fn paper_trials<'py>(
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
