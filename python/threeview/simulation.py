"""The paper's simulation (Sec. 10, Figs. 7-10): Monte Carlo over the noise level, the
three-view methods against the two-view baseline and the PoseLib peers, errors of Eq. (29).

The trials of threeview's own methods run in Rust on all cores (``_core.paper_trials``); the
PoseLib peers run here, on the first ``peer_trials`` trials of each noise level (the same
noisy matches and fundamental matrices).
"""

from __future__ import annotations

import csv
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import _core

METHODS = ("3view", "3view-eq7", "3view-eq8", "2view01", "2view02", "2view12")
PEERS = ("poselib-iter01", "poselib-iter02", "poselib-iter12", "poselib-shared01", "poselib-shared02", "poselib-shared12")
PAIRS = ((0, 1), (0, 2), (1, 2))
# Which pairs' translations and rotations enter a method's E_t and E_R (Eq. 29): the paper's
# three-view quantities are t1, t2, R1, R2 (pairs 01 and 02); a pair's own for two-view.
POSE_PAIRS = {"3view": (0, 1), "3view-eq7": (0, 1), "3view-eq8": (0, 1), "2view01": (0,), "2view02": (1,), "2view12": (2,)}
#: Default noise levels (pixels). The text of the paper does not state the range of its
#: figures; 0.25-2 px spans the regime from "three-view never fails" to frequent two-view
#: failures on this scene (measured), in steps fine enough to draw the curves.
DEFAULT_SIGMAS = tuple(float(s) for s in np.round(np.arange(0.25, 2.01, 0.25), 2))
# PoseLib's RANSAC for the shared-focal peer: the simulated matches have no outliers, so a few
# samples suffice; its defaults (at least 1,000 iterations) cost ~50 ms per call.
RANSAC_PEER = {"max_epipolar_error": 3.0, "min_iterations": 10, "max_iterations": 100}


@dataclass
class SceneParams:
    """The simulated scene (see ``threeview::simulate::PaperSceneParams``)."""

    image_size: tuple[float, float] = (800.0, 800.0)
    focal_lengths: tuple[float, float, float] = (600.0, 600.0, 600.0)
    grid: int = 10
    curvature: float = 1.5
    distance: float = 3.0
    baseline_angle: float = 0.5
    elevation: float = 0.35
    fixation_offset: float = 0.05
    camera1_aim_offset: float = 0.4

    def as_dict(self) -> dict:
        return {k: (tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in self.__dict__.items()}


@dataclass
class Level:
    sigma: float
    trials: int
    failures: dict[str, int]
    rms_f: dict[str, float]
    rms_t: dict[str, float]
    rms_r: dict[str, float]
    peer_trials: int = 0
    seconds: float = 0.0


@dataclass
class SimulationResult:
    scene: SceneParams
    levels: list[Level] = field(default_factory=list)
    seconds: float = 0.0
    peer_seconds: float = 0.0


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if x.size else float("nan")


def _peers(d: dict, scene: dict, n: int) -> dict[str, dict[str, np.ndarray]]:
    """Errors of the PoseLib peers on the first n trials, with the same conventions."""
    import poselib

    w, h = (int(v) for v in scene["image_size"])
    pp = scene["principal_points"]
    f_true = np.array(scene["focal_lengths"])
    R, t = scene["rotations"], scene["translations"]
    out = {}
    for k, (i, j) in enumerate(PAIRS):
        Rt = R[j] @ R[i].T
        Ct = R[i] @ (-R[j].T @ t[j] + R[i].T @ t[i])  # centre of j in i's frame
        it_f = np.full((n, 2), np.nan)
        sh = {"f": np.full((n, 2), np.nan), "t": np.full(n, np.nan), "r": np.full(n, np.nan)}
        for a in range(n):
            F = d["fundamentals"][a, k]
            cams = [{"model": "SIMPLE_PINHOLE", "width": w, "height": h, "params": [600.0, float(pp[c][0]), float(pp[c][1])]} for c in (i, j)]
            if np.all(np.isfinite(F)):
                c1, c2, _ = poselib.focals_from_fundamental_iterative(F, cams[0], cams[1])
                fi, fj = c1.focal(), c2.focal()
                ok = np.isfinite(fi) and np.isfinite(fj) and fi > 0 and fj > 0
                it_f[a] = (f_true[i] - fi, f_true[j] - fj) if ok else (f_true[i], f_true[j])
            x1, x2 = d["matches"][a][k]
            ip, _ = poselib.estimate_shared_focal_relative_pose(x1, x2, pp[i], RANSAC_PEER, {})
            f = ip.camera1.focal()
            if np.isfinite(f) and f > 0:
                sh["f"][a] = (f_true[i] - f, f_true[j] - f)
                Re, te = ip.pose.R, ip.pose.t
                Ce = -Re.T @ te
                sh["t"][a] = np.degrees(np.arctan2(np.linalg.norm(np.cross(Ce, Ct)), Ce @ Ct))
                M = Re @ Rt.T
                s = 0.5 * np.linalg.norm([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])
                sh["r"][a] = np.degrees(np.arctan2(s, 0.5 * (np.trace(M) - 1)))
            else:
                sh["f"][a] = (f_true[i], f_true[j])
                sh["t"][a] = sh["r"][a] = 90.0
        out[f"poselib-iter{i}{j}"] = {"f": it_f}
        out[f"poselib-shared{i}{j}"] = sh
    return out


def run(
    sigmas=DEFAULT_SIGMAS,
    trials: int = 10_000,
    *,
    scene: SceneParams | None = None,
    seed: int = 0,
    peers: bool = True,
    peer_trials: int = 500,
    f0: float = 600.0,
    progress: bool = True,
    executor=None,
) -> SimulationResult:
    """Runs the experiment; ``f0`` is the paper's 600 px by default. ``executor`` (a
    :class:`threeview.executor.Executor`, default serial) runs the trials."""
    from .executor import Executor

    executor = executor or Executor(workers=0)
    scene = scene or SceneParams()
    result = SimulationResult(scene)
    start = time.perf_counter()
    bar = _progress(len(sigmas), progress)
    for level, sigma in enumerate(sigmas):
        t0 = time.perf_counter()
        keep = peer_trials if peers else 0
        d = _paper_trials(executor, scene.as_dict(), float(sigma), int(trials), int(seed + 1_000_003 * level), int(keep), float(f0))
        fails = {m: int(d["failed"][:, k].sum()) for k, m in enumerate(METHODS)}
        rms_f = {m: _rms(d["focal"][:, k, :]) for k, m in enumerate(METHODS)}
        rms_t = {m: _rms(d["translation"][:, k, list(POSE_PAIRS[m])]) for k, m in enumerate(METHODS)}
        rms_r = {m: _rms(d["rotation"][:, k, list(POSE_PAIRS[m])]) for k, m in enumerate(METHODS)}
        lv = Level(float(sigma), int(trials), fails, rms_f, rms_t, rms_r, seconds=time.perf_counter() - t0)
        if peers and keep:
            tp = time.perf_counter()
            for name, e in _peers(d, d["scene"], min(keep, trials)).items():
                lv.rms_f[name] = _rms(e["f"])
                lv.failures[name] = int(np.sum(np.all(e["f"] == np.array(d["scene"]["focal_lengths"])[list(PAIRS[PEERS.index(name) % 3])], axis=1)))
                if "t" in e:
                    lv.rms_t[name], lv.rms_r[name] = _rms(e["t"]), _rms(e["r"])
            lv.peer_trials = min(keep, trials)
            result.peer_seconds += time.perf_counter() - tp
        result.levels.append(lv)
        bar(level + 1, f"sigma {sigma:g}: 3view failures {fails['3view']}, 2view02 failures {fails['2view02']}")
    result.seconds = time.perf_counter() - start
    return result


#: Trials per executor task. Trial t of a noise level has the seed ``seed + t`` however the
#: trials are split, so the results do not depend on this or on the workers.
TRIALS_PER_TASK = 1_000


def _trial_chunk(task: tuple) -> dict:
    """Trials ``start .. start + count`` of one noise level (on a worker)."""
    scene, sigma, start, count, seed, keep, f0 = task
    kept = max(0, min(keep - start, count))
    d = _core.paper_trials(scene, sigma, count, seed + start, kept, f0)
    d["fundamentals"] = d["fundamentals"][:kept]  # only the peers' trials need them: ship no more
    return d


def _paper_trials(executor, scene: dict, sigma: float, trials: int, seed: int, keep: int, f0: float) -> dict:
    """``_core.paper_trials`` split into tasks of ``TRIALS_PER_TASK`` on the executor; the same
    arrays (``fundamentals`` only for the first ``keep`` trials)."""
    tasks = [(scene, sigma, a, min(TRIALS_PER_TASK, trials - a), seed, keep, f0) for a in range(0, trials, TRIALS_PER_TASK)]
    parts: list = [None] * len(tasks)
    for outcome in executor.map(_trial_chunk, tasks, name=f"trials-sigma{sigma:g}"):
        if outcome.error is not None:
            raise outcome.error
        parts[outcome.index] = outcome.value
    d = {k: np.concatenate([p[k] for p in parts]) for k in ("focal", "translation", "rotation", "failed", "fundamentals")}
    d["matches"] = [m for p in parts for m in p["matches"]]
    d["scene"] = parts[0]["scene"]
    return d


def _progress(total: int, enabled: bool):
    try:
        from tqdm import tqdm
    except ImportError:  # plain text progress
        tqdm = None
    if not enabled:
        return lambda *_: None
    if tqdm is not None:
        bar = tqdm(total=total, unit="sigma", file=sys.stderr)

        def update(n, msg):
            bar.set_postfix_str(msg)
            bar.update(n - bar.n)
            if n == total:
                bar.close()

        return update
    return lambda n, msg: print(f"[{n}/{total}] {msg}", file=sys.stderr)


def write_outputs(result: SimulationResult, out: Path) -> list[Path]:
    """CSV per figure, PNG plots in the style of Figs. 7-10, and summary.md."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    names = [n for n in METHODS + PEERS if any(n in lv.rms_f for lv in result.levels)]
    for key, label in (("rms_f", "focal_length_rms_px"), ("rms_t", "translation_rms_deg"), ("rms_r", "rotation_rms_deg"), ("failures", "failures")):
        path = out / f"{label}.csv"
        cols = [n for n in names if any(n in getattr(lv, key) for lv in result.levels)]
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["sigma", "trials", *cols])
            for lv in result.levels:
                w.writerow([lv.sigma, lv.trials, *[getattr(lv, key).get(c, "") for c in cols]])
        written.append(path)
    written += _plots(result, out)
    written.append(_summary(result, out))
    return written


def _plots(result: SimulationResult, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    sig = [lv.sigma for lv in result.levels]
    style = {"3view": ("k", "-", "o"), "3view-eq7": ("tab:gray", "--", "s"), "3view-eq8": ("tab:brown", ":", "^"),
             "2view01": ("tab:blue", "-", "x"), "2view02": ("tab:red", "-", "x"), "2view12": ("tab:green", "-", "x")}
    for key, fname, ylabel, title in (
        ("rms_f", "fig8_focal.png", "RMS error of f (pixels)", "Fig. 8: focal lengths"),
        ("rms_t", "fig9_translation.png", "RMS error of t (degrees)", "Fig. 9: translations"),
        ("rms_r", "fig10_rotation.png", "RMS error of R (degrees)", "Fig. 10: rotations"),
    ):
        fig, ax = plt.subplots(figsize=(6, 4.2), dpi=120)
        for name in METHODS + PEERS:
            ys = [getattr(lv, key).get(name, np.nan) for lv in result.levels]
            if np.all(np.isnan(ys)):
                continue
            c, ls, mk = style.get(name, (None, "-.", "."))
            ax.plot(sig, ys, color=c, linestyle=ls, marker=mk, markersize=4, label=name, linewidth=1.2)
        ax.set_xlabel("sigma (pixels)")
        ax.set_ylabel(ylabel)
        ax.set_yscale("log")
        ax.set_title(f"{title} ({result.levels[0].trials} trials per sigma)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        fig.savefig(out / fname)
        plt.close(fig)
        paths.append(out / fname)
    paths.append(plot_scene(result.scene, out / "fig7_views.png"))
    return paths


def plot_scene(scene: SceneParams, path: Path) -> Path:
    """The three simulated views (Fig. 7)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = _core.paper_scene(scene.as_dict())
    w, h = s["image_size"]
    n = scene.grid
    fig, axes = plt.subplots(1, 3, figsize=(9, 3.2), dpi=120)
    for i, ax in enumerate(axes):
        K = np.array([[s["focal_lengths"][i], 0, s["principal_points"][i][0]], [0, s["focal_lengths"][i], s["principal_points"][i][1]], [0, 0, 1]])
        p = (K @ (s["rotations"][i] @ s["points"].T + s["translations"][i][:, None])).T
        p = p[:, :2] / p[:, 2:3]
        g = p.reshape(n, n, 2)
        for r in range(n):
            ax.plot(g[r, :, 0], g[r, :, 1], "k-", linewidth=0.7)
            ax.plot(g[:, r, 0], g[:, r, 1], "k-", linewidth=0.7)
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_aspect("equal")
        ax.set_title(f"view {i}")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("Simulated views (cameras 0 and 2 nearly fixating)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _summary(result: SimulationResult, out: Path) -> Path:
    lv = result.levels
    lines = [
        "# Simulation summary (paper Sec. 10)",
        "",
        f"Scene: {result.scene}",
        f"Trials per sigma: {lv[0].trials}; PoseLib peers on the first {lv[0].peer_trials} trials of each sigma.",
        f"Time: {result.seconds:.1f} s in all ({result.peer_seconds:.1f} s of it the PoseLib peers).",
        "",
        "## Failures (imaginary focal lengths or other errors) per sigma",
        "",
        "| sigma | " + " | ".join(METHODS) + " |",
        "|---|" + "---|" * len(METHODS),
    ]
    for v in lv:
        lines.append(f"| {v.sigma:g} | " + " | ".join(str(v.failures[m]) for m in METHODS) + " |")
    zero = all(v.failures["3view"] == 0 for v in lv)
    first = next((v.sigma for v in lv if v.failures["3view"] > 0), None)
    lines += ["", f"Three-view (free focal lengths) had {'no' if zero else 'some'} failures over the range"
              + ("." if zero else f" (first at sigma = {first:g})."), ""]
    lines += ["## RMS errors (Eq. 29): three-view against the best two-view pair and the peers", "",
              "| sigma | E_f 3view | E_f best 2view | E_f best PoseLib | E_t 3view | E_t best 2view | E_R 3view | E_R best 2view |",
              "|---|---|---|---|---|---|---|---|"]
    for v in lv:
        b2f = min(v.rms_f[m] for m in METHODS[3:])
        b2t = min(v.rms_t[m] for m in METHODS[3:])
        b2r = min(v.rms_r[m] for m in METHODS[3:])
        pf = [v.rms_f[p] for p in PEERS if p in v.rms_f]
        lines.append(f"| {v.sigma:g} | {v.rms_f['3view']:.2f} | {b2f:.2f} | {min(pf) if pf else float('nan'):.2f} | "
                     f"{v.rms_t['3view']:.3f} | {b2t:.3f} | {v.rms_r['3view']:.3f} | {b2r:.3f} |")
    path = out / "summary.md"
    path.write_text("\n".join(lines) + "\n")
    return path
