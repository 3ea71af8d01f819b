"""The paper's simulation (Sec. 10, Figs. 7-10): Monte Carlo over the noise level, the
three-view methods (the defaults and the paper's method exactly) against the two-view baseline
and the PoseLib peers, errors of Eq. (29) pooled as the paper does and per camera / per pair.

The trials of threeview's own methods run in Rust on all cores (``_core.paper_trials``); the
PoseLib peers run here, on the first ``peer_trials`` trials of each noise level (the same
noisy matches and fundamental matrices). ``run_level`` runs one noise level from a seed.
"""

from __future__ import annotations

import csv
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import _core
from .views import PAIRS

METHODS = ("3view", "3view-paper", "3view-eq7", "3view-eq8", "2view01", "2view02", "2view12")
THREE_VIEW = METHODS[:4]
TWO_VIEW = METHODS[4:]
PEERS = ("poselib-iter01", "poselib-iter02", "poselib-iter12", "poselib-shared01", "poselib-shared02", "poselib-shared12")
# Which pairs' translations and rotations enter a method's E_t and E_R (Eq. 29): the paper's
# three-view quantities are t1, t2, R1, R2 (pairs 01 and 02); a pair's own for two-view.
POSE_PAIRS = {**{m: (0, 1) for m in THREE_VIEW}, "2view01": (0,), "2view02": (1,), "2view12": (2,)}
#: Default noise levels (pixels). The text of the paper does not state the range of its
#: figures; 0.25-3 px goes from "nothing fails" to frequent two-view failures on this scene
#: (measured), in steps fine enough to draw the curves.
DEFAULT_SIGMAS = tuple(float(s) for s in np.round(np.arange(0.25, 3.01, 0.25), 2))
# PoseLib's RANSAC for the shared-focal peer: the simulated matches have no outliers, so a few
# samples suffice; its defaults (at least 1,000 iterations) cost ~50 ms per call.
RANSAC_PEER = {"max_epipolar_error": 3.0, "min_iterations": 10, "max_iterations": 100}


@dataclass
class SceneParams:
    """The simulated scene (see ``threeview::simulate::PaperSceneParams``)."""

    image_size: tuple[float, float] = (800.0, 800.0)
    focal_lengths: tuple[float, float, float] = (600.0, 600.0, 600.0)
    grid: int = 10
    curvature: float = 0.5
    distance: float = 2.0
    baseline_angle: float = 0.9
    elevation: float = 0.6
    fixation_depth: float = 2.0
    fixation_offset: float = 0.05
    camera1_aim_offset: float = 0.0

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
    #: E_f of each camera (f, f', f''), NaN where a method does not estimate it.
    rms_f_camera: dict[str, list[float]] = field(default_factory=dict)
    #: E_t and E_R of each pair (01, 02, 12), NaN where a method does not estimate it.
    rms_t_pair: dict[str, list[float]] = field(default_factory=dict)
    rms_r_pair: dict[str, list[float]] = field(default_factory=dict)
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


def run_level(scene: SceneParams, sigma: float, trials: int, seed: int, *, peers: bool = True, peer_trials: int = 500,
              f0: float = 600.0, executor=None) -> tuple[Level, float]:
    """One noise level: ``trials`` trials from ``seed`` (threeview's methods in Rust on all cores,
    through ``executor`` when given, then the PoseLib peers on the first ``peer_trials``).
    Returns the level and the peers' time."""
    from .executor import Executor

    t0 = time.perf_counter()
    keep = min(peer_trials, trials) if peers else 0
    d = _paper_trials(executor or Executor(workers=0), scene.as_dict(), float(sigma), int(trials), int(seed), int(keep), float(f0))
    if tuple(d["methods"]) != METHODS:
        raise RuntimeError(f"the extension's methods {d['methods']} are not {METHODS}: rebuild it")
    lv = Level(float(sigma), int(trials), {}, {}, {}, {})
    for k, m in enumerate(METHODS):
        lv.failures[m] = int(d["failed"][:, k].sum())
        lv.rms_f[m] = _rms(d["focal"][:, k, :])
        lv.rms_t[m] = _rms(d["translation"][:, k, list(POSE_PAIRS[m])])
        lv.rms_r[m] = _rms(d["rotation"][:, k, list(POSE_PAIRS[m])])
        lv.rms_f_camera[m] = [_rms(d["focal"][:, k, c]) for c in range(3)]
        lv.rms_t_pair[m] = [_rms(d["translation"][:, k, p]) for p in range(3)]
        lv.rms_r_pair[m] = [_rms(d["rotation"][:, k, p]) for p in range(3)]
    peer_seconds = 0.0
    if keep:
        tp = time.perf_counter()
        f_true = np.array(d["scene"]["focal_lengths"])
        for name, e in _peers(d, d["scene"], keep).items():
            pair = PAIRS[PEERS.index(name) % 3]
            lv.rms_f[name] = _rms(e["f"])
            lv.rms_f_camera[name] = [_rms(e["f"][:, pair.index(c)]) if c in pair else float("nan") for c in range(3)]
            lv.failures[name] = int(np.sum(np.all(e["f"] == f_true[list(pair)], axis=1)))
            if "t" in e:
                lv.rms_t[name], lv.rms_r[name] = _rms(e["t"]), _rms(e["r"])
        lv.peer_trials = keep
        peer_seconds = time.perf_counter() - tp
    lv.seconds = time.perf_counter() - t0
    return lv, peer_seconds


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
    """Runs the experiment; ``f0`` is the paper's 600 px by default. Level ``k`` is seeded with
    ``seed + 1_000_003 k`` so that levels never share trials. ``executor`` (a
    :class:`threeview.executor.Executor`, default serial) runs the trials."""
    from .executor import Executor

    executor = executor or Executor(workers=0)
    scene = scene or SceneParams()
    result = SimulationResult(scene)
    start = time.perf_counter()
    with _progress(len(sigmas), progress) as bar:
        for level, sigma in enumerate(sigmas):
            lv, peer_seconds = run_level(scene, sigma, trials, seed + 1_000_003 * level, peers=peers, peer_trials=peer_trials, f0=f0,
                                         executor=executor)
            result.peer_seconds += peer_seconds
            result.levels.append(lv)
            bar(level + 1, f"sigma {sigma:g}: 3view failures {lv.failures['3view']}, 2view02 failures {lv.failures['2view02']}")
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
    d["scene"], d["methods"] = parts[0]["scene"], parts[0]["methods"]
    return d


@contextmanager
def _progress(total: int, enabled: bool):
    """An update(n, message) callback; the bar is closed however the run ends (an interrupted
    run must not leave it drawn over the traceback)."""
    try:
        from tqdm import tqdm
    except ImportError:  # plain text progress
        tqdm = None
    if not enabled:
        yield lambda *_: None
    elif tqdm is None:
        yield lambda n, msg: print(f"[{n}/{total}] {msg}", file=sys.stderr)
    else:
        bar = tqdm(total=total, unit="sigma", file=sys.stderr)

        def update(n, msg):
            bar.set_postfix_str(msg)
            bar.update(n - bar.n)

        try:
            yield update
        finally:
            bar.close()


def write_outputs(result: SimulationResult, out: Path) -> list[Path]:
    """CSV per figure (pooled, per camera, per pair), PNG plots in the style of Figs. 7-10,
    and summary.md."""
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
    for key, label, parts in (("rms_f_camera", "focal_length_rms_px_per_camera", ("f", "f'", "f''")),
                              ("rms_t_pair", "translation_rms_deg_per_pair", ("01", "02", "12")),
                              ("rms_r_pair", "rotation_rms_deg_per_pair", ("01", "02", "12"))):
        path = out / f"{label}.csv"
        cols = [n for n in names if any(n in getattr(lv, key) for lv in result.levels)]
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["sigma", "trials", *[f"{n} {q}" for n in cols for q in parts]])
            for lv in result.levels:
                w.writerow([lv.sigma, lv.trials, *[v for n in cols for v in getattr(lv, key).get(n, [""] * 3)]])
        written.append(path)
    written += _plots(result, out)
    written.append(_summary(result, out))
    return written


STYLE = {"3view": ("k", "-", "o"), "3view-paper": ("tab:purple", "-.", "D"), "3view-eq7": ("tab:gray", "--", "s"),
         "3view-eq8": ("tab:brown", ":", "^"), "2view01": ("tab:blue", "-", "x"), "2view02": ("tab:red", "-", "x"),
         "2view12": ("tab:green", "-", "x")}


def _plots(result: SimulationResult, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    sig = [lv.sigma for lv in result.levels]
    trials = result.levels[0].trials

    def draw(ax, values_of, names):
        for name in names:
            ys = [values_of(lv, name) for lv in result.levels]
            if np.all(np.isnan(ys)):
                continue
            c, ls, mk = STYLE.get(name, (None, "-.", "."))
            ax.plot(sig, ys, color=c, linestyle=ls, marker=mk, markersize=4, label=name, linewidth=1.2)
        ax.set_xlabel("sigma (pixels)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)

    for key, fname, ylabel, title in (
        ("rms_f", "fig8_focal.png", "RMS error of f (pixels)", "Fig. 8: focal lengths, pooled"),
        ("rms_t", "fig9_translation.png", "RMS error of t (degrees)", "Fig. 9: translations, pooled"),
        ("rms_r", "fig10_rotation.png", "RMS error of R (degrees)", "Fig. 10: rotations, pooled"),
    ):
        fig, ax = plt.subplots(figsize=(6, 4.2), dpi=120)
        draw(ax, lambda lv, n: getattr(lv, key).get(n, np.nan), METHODS + PEERS)
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title} ({trials} trials per sigma)")
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        fig.savefig(out / fname)
        plt.close(fig)
        paths.append(out / fname)
    for key, fname, ylabel, parts in (
        ("rms_f_camera", "fig8_focal_per_camera.png", "RMS error (pixels)", ("f (camera 0)", "f' (camera 1)", "f'' (camera 2)")),
        ("rms_t_pair", "fig9_translation_per_pair.png", "RMS error (degrees)", ("t of pair 01", "t of pair 02", "t of pair 12")),
        ("rms_r_pair", "fig10_rotation_per_pair.png", "RMS error (degrees)", ("R of pair 01", "R of pair 02", "R of pair 12")),
    ):
        fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), dpi=110, sharey=True)
        for q, ax in enumerate(axes):
            draw(ax, lambda lv, n: getattr(lv, key).get(n, [np.nan] * 3)[q], METHODS)
            ax.set_title(f"{parts[q]} ({trials} trials per sigma)", fontsize=9)
        axes[0].set_ylabel(ylabel)
        # One legend for the three panels: a pairwise method is missing from the panels of the
        # camera or pair it does not estimate.
        handles = {lab: h for ax in axes for h, lab in zip(*ax.get_legend_handles_labels())}
        axes[0].legend(handles.values(), handles.keys(), fontsize=7, ncol=2)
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
    path = out / "summary.md"
    path.write_text(summary_text(result))
    return path


def _provenance() -> str:
    import datetime
    import subprocess

    repo = Path(__file__).resolve().parents[2]
    git = lambda *a: subprocess.run(["git", *a], cwd=repo, capture_output=True, text=True).stdout.strip()  # noqa: E731
    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = " (with uncommitted changes)" if git("status", "--porcelain", "--untracked-files=no") else ""
    return f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M UTC}, threeview {__import__('threeview').__version__}, commit {commit}{dirty}"


def _ratio_range(values) -> str:
    v = [x for x in values if np.isfinite(x)]
    return f"{min(v):.2f}-{max(v):.2f}" if v else "-"


def summary_text(result: SimulationResult) -> str:
    """The tables and the paper's claims, each judged on this run's numbers."""
    lv = result.levels
    geo = _core.paper_scene(result.scene.as_dict())
    fx = geo["fixation_distance_px"]
    fp = geo["footprints"]
    fmt = lambda v: f"{v:.2f}" if np.isfinite(v) else "-"  # noqa: E731
    lines = [
        "# Simulation summary (paper Sec. 10)",
        "",
        f"Run: {_provenance()}.",
        f"Scene: {result.scene}.",
        f"Fixation distance (px; 0 = optical axes meet): pair 01 {fx[0]:.1f}, pair 02 {fx[1]:.1f}, pair 12 {fx[2]:.1f}. "
        "Grid footprint (x range, y range in px): " + "; ".join(f"view {i} {b[0]:.0f}-{b[1]:.0f}, {b[2]:.0f}-{b[3]:.0f}" for i, b in enumerate(fp)) + ".",
        f"Trials per sigma: {lv[0].trials}; PoseLib peers on the first {lv[0].peer_trials} trials of each sigma.",
        f"Time: {result.seconds:.1f} s in all ({result.peer_seconds:.1f} s of it the PoseLib peers).",
        "",
        "## Failures (imaginary focal lengths or other errors) per sigma",
        "",
        "| sigma | " + " | ".join(METHODS) + " |",
        "|---|" + "---|" * len(METHODS),
    ]
    lines += [f"| {v.sigma:g} | " + " | ".join(str(v.failures[m]) for m in METHODS) + " |" for v in lv]
    lines += ["", "## E_f per camera (px): f, f', f''", "", "| sigma | " + " | ".join(METHODS) + " |", "|---|" + "---|" * len(METHODS)]
    lines += [f"| {v.sigma:g} | " + " | ".join(" / ".join(fmt(x) for x in v.rms_f_camera[m] if np.isfinite(x)) for m in METHODS) + " |" for v in lv]
    lines += ["", "## E_t per baseline (deg): pairs 01, 02, 12", "", "| sigma | " + " | ".join(METHODS) + " |", "|---|" + "---|" * len(METHODS)]
    lines += [f"| {v.sigma:g} | " + " | ".join(" / ".join(fmt(x) for x in v.rms_t_pair[m] if np.isfinite(x)) for m in METHODS) + " |" for v in lv]
    lines += ["", "## E_R per pair (deg): pairs 01, 02, 12", "", "| sigma | " + " | ".join(METHODS) + " |", "|---|" + "---|" * len(METHODS)]
    lines += [f"| {v.sigma:g} | " + " | ".join(" / ".join(fmt(x) for x in v.rms_r_pair[m] if np.isfinite(x)) for m in METHODS) + " |" for v in lv]
    lines += ["", "## Pooled RMS errors (Eq. 29; three-view's E_t and E_R over t1, t2, R1, R2)", "",
              "| sigma | " + " | ".join(f"E_f {m}" for m in METHODS) + " | E_f best PoseLib | E_t 3view | E_t 3view-paper | E_t 2view01 | E_t 2view02 | E_R 3view | E_R 2view01 | E_R 2view02 |",
              "|---|" + "---|" * (len(METHODS) + 8)]
    for v in lv:
        pf = [v.rms_f[p] for p in PEERS if p in v.rms_f]
        lines.append(f"| {v.sigma:g} | " + " | ".join(fmt(v.rms_f[m]) for m in METHODS) + f" | {fmt(min(pf)) if pf else '-'} | "
                     + " | ".join(fmt(x) for x in (v.rms_t["3view"], v.rms_t["3view-paper"], v.rms_t["2view01"], v.rms_t["2view02"],
                                                   v.rms_r["3view"], v.rms_r["2view01"], v.rms_r["2view02"])) + " |")
    lines += ["", "## The paper's claims, judged on this run", ""]
    lines += _claims(result)
    return "\n".join(lines) + "\n"


def _holds_up_to(levels, flags) -> str:
    """'for sigma <= s' over the leading run of levels where the claim holds, with where it stops."""
    n = next((k for k, ok in enumerate(flags) if not ok), len(flags))
    if n == len(flags):
        return f"**Reproduced** at every sigma, {levels[0].sigma:g}-{levels[-1].sigma:g} px"
    if n == 0:
        return f"**Not reproduced**, not even at sigma {levels[0].sigma:g} px"
    return f"**Reproduced for sigma <= {levels[n - 1].sigma:g} px**, not from {levels[n].sigma:g} px"


def _claims(result: SimulationResult) -> list[str]:
    lv = result.levels
    span = f"sigma {lv[0].sigma:g}-{lv[-1].sigma:g} px"
    out = []
    # 1. The fixating pair 0-2: large errors of f and f'' (and failures); the other pairs not.
    r02 = [min(v.rms_f_camera["2view02"][0], v.rms_f_camera["2view02"][2]) / max(v.rms_f_camera["3view"][0], v.rms_f_camera["3view"][2]) for v in lv]
    out.append(f"1. *f and f'' from the nearly fixating pair 0-2 have large errors (Fig. 8).* {_holds_up_to(lv, [r > 2 for r in r02])} "
               f"(taken as: 2view02's E_f of f and of f'' more than twice three-view's): the ratio is {_ratio_range(r02)} over {span}. "
               f"Only that pair: 2view12's pooled E_f is below 2view02's at {'every' if all(v.rms_f['2view12'] < v.rms_f['2view02'] for v in lv) else 'not every'} "
               f"sigma (ratio {_ratio_range([v.rms_f['2view12'] / v.rms_f['2view02'] for v in lv])}; 2view01: "
               f"{_ratio_range([v.rms_f['2view01'] / v.rms_f['2view02'] for v in lv])}).")
    # 2. No imaginary focal lengths for three-view in the noise range.
    for m in ("3view", "3view-paper"):
        fails = [v.failures[m] for v in lv]
        n0 = next((k for k, f in enumerate(fails) if f), len(fails))
        text = (f"{'2' if m == '3view' else '2b'}. *No imaginary focal lengths for three-view in this noise range* ({m}). "
                f"{_holds_up_to(lv, [f == 0 for f in fails])}: {n0 * lv[0].trials} trials without a failure")
        if n0 < len(fails):
            last = lv[-1]
            text += (f"; then {', '.join(f'{v.sigma:g}: {v.failures[m]}' for v in lv[n0:])} failures per {lv[0].trials}. At "
                     f"{last.sigma:g} px three-view fails {'more' if last.failures[m] > max(last.failures[p] for p in TWO_VIEW) else 'less'} often "
                     f"than every pair ({', '.join(f'{p} {last.failures[p]}' for p in TWO_VIEW)}): any of its three focal lengths "
                     f"imaginary fails it")
        out.append(text + ". (The paper does not state its noise range.)")
    # 3. Three-view more accurate than two-view, for f, t and R: against every pair and against
    # the fixating pair 0-2 (the paper's comparison).
    for key, what in (("rms_f", "E_f, Fig. 8"), ("rms_t", "E_t, Fig. 9"), ("rms_r", "E_R, Fig. 10")):
        against = {m: [getattr(v, key)["3view"] / getattr(v, key)[m] for v in lv] for m in TWO_VIEW}
        every = [all(against[m][k] < 1 for m in TWO_VIEW) for k in range(len(lv))]
        fixating = [r < 1 for r in against["2view02"]]
        out.append(f"3{'abc'[('rms_f', 'rms_t', 'rms_r').index(key)]}. *Three-view is more accurate than two-view ({what}).* "
                   f"Against the fixating pair 0-2: {_holds_up_to(lv, fixating)}; against every pair: {_holds_up_to(lv, every)}. "
                   f"3view / 2view ratio: " + ", ".join(f"{m} {_ratio_range(r)}" for m, r in against.items()) + ".")
    # 4. The paper's method exactly against the defaults.
    rf = [v.rms_f["3view-paper"] / v.rms_f["3view"] for v in lv]
    rt = [v.rms_t["3view-paper"] / v.rms_t["3view"] for v in lv]
    out.append(f"4. *The paper's method exactly (single start at f0, Rules 1-2, plain alternation) against the defaults.* "
               f"E_f ratio paper / default {_ratio_range(rf)}, E_t ratio {_ratio_range(rt)}; failures "
               f"{sum(v.failures['3view-paper'] for v in lv)} against {sum(v.failures['3view'] for v in lv)} in all.")
    # 5. The equal-focal variants (Sec. 3).
    out.append("5. *Equal focal lengths (Sec. 3; the paper calls the effect inconclusive).* E_f ratio to free focal lengths: "
               f"Eq. (7) {_ratio_range([v.rms_f['3view-eq7'] / v.rms_f['3view'] for v in lv])}, "
               f"Eq. (8) {_ratio_range([v.rms_f['3view-eq8'] / v.rms_f['3view'] for v in lv])}; failures Eq. (7) "
               f"{sum(v.failures['3view-eq7'] for v in lv)}, Eq. (8) {sum(v.failures['3view-eq8'] for v in lv)}, free {sum(v.failures['3view'] for v in lv)} in all.")
    return out
