"""Pictures of a reconstruction: inlier matches, the point cloud by source pair with the cameras
(paper Fig. 12), the pairwise two-view reconstructions (Fig. 12(b)-(d)), initial against refined
points and the reprojection errors (Fig. 15), and an interactive self-contained HTML view.

Views use camera 0's frame (x right, y down, z forward): "front" looks along z, "side" along x.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .export import atomic_write_text
from .points import SOURCE_NAMES, THREE_VIEW

SOURCE_COLOURS = {THREE_VIEW: "#d62728", 0: "#1f77b4", 1: "#2ca02c", 2: "#ff7f0e"}
MAX_MATCH_LINES = 250
#: Resolution of the saved pictures (dots per inch).
DPI = 110


def _figure(*args, **kw):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, plt.subplots(*args, **kw)


def _save(plt, fig, path: Path) -> Path:
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    # zlib level 1: a third of the default's encoding time for files ~20 % larger.
    fig.savefig(tmp, dpi=DPI, bbox_inches="tight", pil_kwargs={"compress_level": 1})
    plt.close(fig)
    tmp.replace(path)
    return path


def plot_matches(images, rec, path: Path, seed: int = 0) -> Path:
    """The three pairs side by side with (a sample of) their inlier matches."""
    import cv2
    from matplotlib.collections import LineCollection

    width_in = 12
    plt, (fig, axes) = _figure(3, 1, figsize=(width_in, 13))
    rng = np.random.default_rng(seed)
    for ax, r in zip(axes, rec.pairs):
        i, j = r.pair
        a, b = (np.asarray(images[k]) for k in (i, j))
        a, b = (im[:, :, ::-1] if im.ndim == 3 else np.repeat(im[:, :, None], 3, axis=2) for im in (a, b))
        # Drawn at the resolution the figure shows: matplotlib's resampling of full-size images
        # took most of the output writing (7 s of a Strecha triplet's 9 s).
        scale = min(1.0, width_in * DPI / (a.shape[1] + b.shape[1]))
        a, b = (cv2.resize(im, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else im for im in (a, b))
        h = max(a.shape[0], b.shape[0])
        canvas = np.zeros((h, a.shape[1] + b.shape[1], 3), np.uint8)
        canvas[: a.shape[0], : a.shape[1]] = a
        canvas[: b.shape[0], a.shape[1]:] = b
        ax.imshow(canvas)
        m = r.inlier_matches
        sample = m[rng.choice(len(m), size=min(len(m), MAX_MATCH_LINES), replace=False)]
        p, q = rec.keypoints[i][sample[:, 0]] * scale, rec.keypoints[j][sample[:, 1]] * scale
        colours = plt.cm.hsv(rng.uniform(size=len(sample)))
        segments = np.stack([p, q + [a.shape[1], 0.0]], axis=1)
        ax.add_collection(LineCollection(segments, colors=colours, linewidths=0.6, alpha=0.8))
        ax.set_title(f"pair {i}-{j}: {r.inliers} inliers of {r.matches} matches ({len(sample)} drawn), "
                     f"mean Sampson {r.mean_sampson_px:.2f} px; two-view: {r.two_view}", fontsize=9)
        ax.axis("off")
    return _save(plt, fig, path)


def _limits(xyz: np.ndarray) -> np.ndarray:
    """Axis limits from the 2nd-98th percentiles, so a few far points do not squash the view."""
    lo, hi = np.nanpercentile(xyz, 2, axis=0), np.nanpercentile(xyz, 98, axis=0)
    pad = 0.1 * (hi - lo) + 1e-9
    return np.c_[lo - pad, hi + pad]


def _draw_cameras(ax, cameras, axes: tuple[int, int], size: float, colour="k") -> None:
    for k, c in enumerate(cameras):
        C = c.centre
        ray = c.R.T @ np.array([0.0, 0.0, 1.0]) * size
        ax.plot([C[axes[0]], C[axes[0]] + ray[axes[0]]], [C[axes[1]], C[axes[1]] + ray[axes[1]]], "-", color=colour, lw=1.5)
        ax.plot(C[axes[0]], C[axes[1]], "^", color=colour, ms=7)
        ax.annotate(str(k), (C[axes[0]], C[axes[1]]), textcoords="offset points", xytext=(4, 4), fontsize=9)


def _views(axes_pair, xyz_sets, cameras, title: str) -> None:
    """Front (x, y) and side (z, y) scatter of labelled point sets [(xyz, colour, label)]."""
    centres = np.array([c.centre for c in cameras])
    lim = _limits(np.vstack([s[0] for s in xyz_sets if len(s[0])] + [centres]))
    lim = np.c_[np.minimum(lim[:, 0], centres.min(axis=0)), np.maximum(lim[:, 1], centres.max(axis=0))]
    scale = float(np.max(lim[:, 1] - lim[:, 0])) * 0.08
    for ax, (u, v), name in zip(axes_pair, ((0, 1), (2, 1)), ("front (x, y)", "side (z, y)")):
        for xyz, colour, label in xyz_sets:
            ax.scatter(xyz[:, u], xyz[:, v], s=2, c=colour, label=label, alpha=0.7, linewidths=0)
        _draw_cameras(ax, cameras, (u, v), scale)
        ax.set_xlim(*lim[u])
        ax.set_ylim(lim[v][1], lim[v][0])  # y down, as in the images
        ax.set_aspect("equal")
        ax.set_title(f"{title}: {name}", fontsize=10)
        ax.set_xlabel("xyz"[u])
        ax.set_ylabel("xyz"[v])
    axes_pair[0].legend(markerscale=4, fontsize=8, loc="best")


def plot_points(cloud, cameras, path: Path, title: str = "initial points") -> Path:
    """Front and side views of the converged points coloured by source (Fig. 12(a))."""
    plt, (fig, axes) = _figure(1, 2, figsize=(13, 6))
    ok = cloud.converged
    sets = [(cloud.xyz[ok & (cloud.source == k)], SOURCE_COLOURS[k], f"{SOURCE_NAMES[k]} ({int(np.sum(ok & (cloud.source == k)))})")
            for k in (THREE_VIEW, 0, 1, 2)]
    _views(axes, sets, cameras, title)
    return _save(plt, fig, path)


def plot_two_view(reconstructions, path: Path) -> Path:
    """Each pair's own two-view reconstruction (Fig. 12(b)-(d)): [(pair, xyz or None, text)]."""
    plt, (fig, axes) = _figure(2, 3, figsize=(16, 10))
    for col, (pair, xyz, cameras, text) in enumerate(reconstructions):
        top, bottom = axes[0, col], axes[1, col]
        if xyz is None:
            for ax in (top, bottom):
                ax.text(0.5, 0.5, f"pair {pair[0]}-{pair[1]}\n{text}", ha="center", va="center", wrap=True, fontsize=9)
                ax.axis("off")
            continue
        _views((top, bottom), [(xyz, SOURCE_COLOURS[col], f"pair {pair[0]}{pair[1]} ({len(xyz)})")], cameras, f"two-view {pair[0]}-{pair[1]}")
        top.set_title(f"two-view {pair[0]}-{pair[1]}: {text}", fontsize=9)
    return _save(plt, fig, path)


def plot_refinement(rec, path: Path) -> Path:
    """Initial and refined points together (Fig. 15), front and side, and the histogram of the
    reprojection errors before and after bundle adjustment."""
    r = rec.refinement
    plt, (fig, axes) = _figure(1, 3, figsize=(18, 6))
    kept = r.kept
    init = rec.points.xyz[kept]
    _views(axes[:2], [(init, "#1f77b4", f"initial ({len(init)})"), (r.xyz[kept], "#d62728", "refined")], r.cameras, "initial and refined")
    hi = float(np.percentile(r.errors_before_px, 99)) if len(r.errors_before_px) else 1.0
    bins = np.linspace(0, max(hi, 3 * float(np.percentile(r.errors_after_px, 99))), 60)
    axes[2].hist(np.clip(r.errors_before_px, 0, bins[-1]), bins=bins, alpha=0.6, label=f"initial, RMS {r.initial_rms_px:.2f} px")
    axes[2].hist(np.clip(r.errors_after_px, 0, bins[-1]), bins=bins, alpha=0.6, label=f"refined, RMS {r.final_rms_px:.2f} px")
    axes[2].set_xlabel("reprojection error per observation (px)")
    axes[2].set_ylabel("observations")
    axes[2].legend()
    axes[2].set_title(f"bundle adjustment: {r.iterations} iterations, {r.termination}", fontsize=10)
    return _save(plt, fig, path)


def _frustum(camera, size: tuple[int, int], depth: float) -> np.ndarray:
    """Corner rays of the image at ``depth`` in world coordinates, as a closed line strip
    through the centre (16 points)."""
    w, h = size
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], float)
    rays = (corners - camera.principal_point) / camera.focal_length
    pts = np.c_[rays, np.ones(4)] * depth
    world = (pts - camera.t) @ camera.R
    C = camera.centre
    path = [C, world[0], world[1], C, world[1], world[2], C, world[2], world[3], C, world[3], world[0]]
    return np.array(path)


def write_html(path: Path, xyz: np.ndarray, colors, cameras, image_sizes, title: str = "threeview reconstruction") -> Path:
    """A single self-contained HTML file (plotly.js embedded): points in their colours and the
    camera frusta; rotate, zoom and hover in any browser, offline."""
    import plotly.io as pio

    ok = np.isfinite(xyz).all(axis=1)
    centres = np.array([c.centre for c in cameras])
    lim = _limits(np.vstack([xyz[ok], centres]))
    # Points far outside the bulk (2-98 % box) are left out so that they do not shrink the view.
    ok &= np.all((xyz >= lim[:, 0]) & (xyz <= lim[:, 1]), axis=1) if ok.any() else ok
    pts = xyz[ok]
    rgb = np.full((len(pts), 3), 120) if colors is None else np.asarray(colors)[ok]
    extent = np.ptp(np.vstack([pts, centres]), axis=0).max() if len(pts) else 1.0
    depth = 0.08 * float(extent)
    traces = [dict(type="scatter3d", x=pts[:, 0], y=pts[:, 1], z=pts[:, 2], mode="markers", name=f"points ({len(pts)})",
                   marker=dict(size=2, color=[f"rgb({r},{g},{b})" for r, g, b in rgb]))]
    for k, (c, size) in enumerate(zip(cameras, image_sizes)):
        f = _frustum(c, size, depth)
        traces.append(dict(type="scatter3d", x=f[:, 0], y=f[:, 1], z=f[:, 2], mode="lines", name=f"camera {k} (f={c.focal_length:.1f})",
                           line=dict(width=5)))
    # Camera 0's frame has y down: look from behind camera 0 with -y up.
    layout = dict(title=dict(text=title), scene=dict(aspectmode="data", camera=dict(up=dict(x=0, y=-1, z=0), eye=dict(x=0.4, y=-0.8, z=-1.8))),
                  margin=dict(l=0, r=0, t=40, b=0))
    # Written unvalidated: plotly's per-element validation of the colour strings took 0.6 s.
    html = pio.to_html(dict(data=traces, layout=layout), include_plotlyjs=True, full_html=True, validate=False)
    atomic_write_text(Path(path), html)
    return Path(path)
