"""Pictures of a reconstruction: inlier matches, the point cloud by source pair with the cameras
(paper Fig. 12), the pairwise two-view reconstructions (Fig. 12(b)-(d)), initial against refined
points and the reprojection errors (Fig. 15), and an interactive self-contained HTML view.

Views use camera 0's frame (x right, y down, z forward): "front" looks along z, "side" along x.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .export import atomic_write_bytes, atomic_write_text
from .points import SOURCE_NAMES, THREE_VIEW

SOURCE_COLOURS = {THREE_VIEW: "#d62728", 0: "#1f77b4", 1: "#2ca02c", 2: "#ff7f0e"}
MAX_MATCH_LINES = 250
#: Width of the two images side by side in matches.png (pixels), its titles' size and margin.
MATCH_WIDTH = 1320
MATCH_TITLE_PX = 15
MATCH_MARGIN = 8
#: Fractional bits of the match lines' end points (sub-pixel drawing, cv2.line's ``shift``).
LINE_SHIFT = 4
#: Resolution of the saved pictures (dots per inch).
DPI = 110
#: White margin around the drawn part of a figure (matplotlib's ``pad_inches`` 0.1 at ``DPI``).
CROP_PAD_PX = 11


def new_figure(*args, **kw):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, plt.subplots(*args, dpi=DPI, **kw)


def save_figure(plt, fig, path: Path) -> Path:
    """The figure as PNG, cropped to what is drawn plus a margin of ``CROP_PAD_PX``. This is the
    picture of ``savefig(bbox_inches="tight")`` (matplotlib's default margins leave room for the
    labels), which drew the figure twice and took a third of the plotting."""
    import cv2

    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[:, :, :3]
    plt.close(fig)
    inked = np.any(rgb != 255, axis=2)
    rows, cols = np.flatnonzero(inked.any(axis=1)), np.flatnonzero(inked.any(axis=0))
    if len(rows):
        top, bottom = max(rows[0] - CROP_PAD_PX, 0), rows[-1] + 1 + CROP_PAD_PX
        left, right = max(cols[0] - CROP_PAD_PX, 0), cols[-1] + 1 + CROP_PAD_PX
        rgb = rgb[top:bottom, left:right]
    return _write_png(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _write_png(path: Path, bgr: np.ndarray, *, photo: bool = False) -> Path:
    """A BGR picture as PNG, written under a temporary name: zlib level 1, run-length matching
    and one row filter rather than libpng's trial of all five per row (the "sub" filter for
    photographs, none for figures of flat colours). Against Pillow's level 1, which wrote them
    before: half the time for matches.png (5 % smaller), a third for a figure (up to 30 % larger)."""
    import cv2

    flt = cv2.IMWRITE_PNG_FILTER_SUB if photo else cv2.IMWRITE_PNG_FILTER_NONE
    ok, png = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
                                         cv2.IMWRITE_PNG_FILTER, flt])
    if not ok:
        raise OSError(f"cannot encode {path} as PNG")
    atomic_write_bytes(Path(path), png.tobytes())
    return Path(path)


def plot_matches(images, rec, path: Path, seed: int = 0) -> Path:
    """The three pairs stacked, each the two images side by side (at most ``MATCH_WIDTH`` pixels
    wide) under a line of numbers, with (a sample of) their inlier matches. Drawn with OpenCV
    (lines) and Pillow (text): matplotlib's figure of the same took 5x the CPU time."""
    import cv2

    rng = np.random.default_rng(seed)
    scale = min(1.0, MATCH_WIDTH / max(images[i].shape[1] + images[j].shape[1] for i, j in (r.pair for r in rec.pairs)))
    small = {}  # each image is in two pairs: resized once (INTER_AREA is most of the drawing)
    for k in {k for r in rec.pairs for k in r.pair}:
        im = np.asarray(images[k])
        im = im if im.ndim == 3 else cv2.cvtColor(im, cv2.COLOR_GRAY2BGR)
        size = (max(1, round(im.shape[1] * scale)), max(1, round(im.shape[0] * scale)))
        small[k] = cv2.resize(im, size, interpolation=cv2.INTER_AREA) if scale < 1 else im
    rows = []
    for r in rec.pairs:
        i, j = r.pair
        a, b = small[i], small[j]
        canvas = np.zeros((max(a.shape[0], b.shape[0]), a.shape[1] + b.shape[1], 3), np.uint8)
        canvas[: a.shape[0], : a.shape[1]] = a
        canvas[: b.shape[0], a.shape[1]:] = b
        m = r.inlier_matches
        sample = m[rng.choice(len(m), size=min(len(m), MAX_MATCH_LINES), replace=False)]
        p, q = rec.keypoints[i][sample[:, 0]] * scale, rec.keypoints[j][sample[:, 1]] * scale
        # A random hue per line (full saturation and value), as matplotlib's "hsv" colour map.
        hues = np.round(rng.uniform(size=len(sample)) * 179).astype(np.uint8)
        full = np.full_like(hues, 255)
        colours = cv2.cvtColor(np.stack([hues, full, full], axis=1)[None], cv2.COLOR_HSV2BGR)[0]
        lines = canvas.copy()
        ends = np.round(np.c_[p, q + [a.shape[1], 0.0]] * (1 << LINE_SHIFT)).astype(np.int64)
        for (x0, y0, x1, y1), colour in zip(ends.tolist(), colours.tolist()):
            cv2.line(lines, (x0, y0), (x1, y1), colour, 1, cv2.LINE_AA, LINE_SHIFT)
        canvas = cv2.addWeighted(lines, 0.8, canvas, 0.2, 0.0)  # lines at 80 % opacity, the image shows through
        title = (f"pair {i}-{j}: {r.inliers} inliers of {r.matches} matches ({len(sample)} drawn), "
                 f"mean Sampson {r.mean_sampson_px:.2f} px; two-view: {r.two_view}")
        rows.append((title, canvas))
    font = _font(MATCH_TITLE_PX)
    width = max(max(c.shape[1] for _, c in rows), *(math.ceil(font.getlength(t)) for t, _ in rows)) + 2 * MATCH_MARGIN
    parts = []
    for title, canvas in rows:
        parts.append(_title_strip(title, width, font))
        x = (width - canvas.shape[1]) // 2
        parts.append(cv2.copyMakeBorder(canvas, 0, 0, x, width - canvas.shape[1] - x, cv2.BORDER_CONSTANT, value=(255, 255, 255)))
    parts.append(np.full((MATCH_MARGIN, width, 3), 255, np.uint8))
    return _write_png(path, np.vstack(parts), photo=True)


def _font(size: int):
    """DejaVu Sans, the font of the matplotlib figures (matplotlib ships it)."""
    import matplotlib
    from PIL import ImageFont

    return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"), size)


def _title_strip(text: str, width: int, font) -> np.ndarray:
    """A white band ``width`` pixels wide with ``text`` centred in black."""
    from PIL import Image, ImageDraw

    height = round(2.2 * font.size)
    strip = Image.new("RGB", (width, height), (255, 255, 255))
    ImageDraw.Draw(strip).text((width / 2, height / 2), text, fill=(0, 0, 0), font=font, anchor="mm")
    return np.asarray(strip)  # black on white: the same in RGB and BGR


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
    points = np.vstack([s[0] for s in xyz_sets] + [centres])
    axes_pair[0].legend(markerscale=4, fontsize=8, loc=_emptiest_corner(points[:, 0], points[:, 1], lim[0], lim[1]))


def _emptiest_corner(u: np.ndarray, v: np.ndarray, u_lim, v_lim) -> str:
    """The legend's place in a view (v downwards): the corner with the fewest points in a box
    of a third by a quarter of the axes. matplotlib's loc="best" searches the drawn points on
    every draw, a fifth of the time of these figures."""
    fu = (u - u_lim[0]) / (u_lim[1] - u_lim[0])
    fv = (v - v_lim[0]) / (v_lim[1] - v_lim[0])  # 0 at the top
    counts = {}
    for name, left, top in (("upper right", False, True), ("upper left", True, True),
                            ("lower left", True, False), ("lower right", False, False)):
        inside_u = fu < 1 / 3 if left else fu > 2 / 3
        inside_v = fv < 1 / 4 if top else fv > 3 / 4
        counts[name] = int(np.sum(inside_u & inside_v & (fu >= 0) & (fu <= 1) & (fv >= 0) & (fv <= 1)))
    return min(counts, key=counts.get)  # the first of a tie: upper right, as matplotlib prefers


def plot_points(cloud, cameras, path: Path, title: str = "initial points") -> Path:
    """Front and side views of the converged points coloured by source (Fig. 12(a))."""
    plt, (fig, axes) = new_figure(1, 2, figsize=(13, 6))
    ok = cloud.converged
    sets = [(cloud.xyz[ok & (cloud.source == k)], SOURCE_COLOURS[k], f"{SOURCE_NAMES[k]} ({int(np.sum(ok & (cloud.source == k)))})")
            for k in (THREE_VIEW, 0, 1, 2)]
    _views(axes, sets, cameras, title)
    return save_figure(plt, fig, path)


def plot_two_view(reconstructions, path: Path) -> Path:
    """Each pair's own two-view reconstruction (Fig. 12(b)-(d)): [(pair, xyz or None, text)]."""
    plt, (fig, axes) = new_figure(2, 3, figsize=(16, 10))
    for col, (pair, xyz, cameras, text) in enumerate(reconstructions):
        top, bottom = axes[0, col], axes[1, col]
        if xyz is None:
            for ax in (top, bottom):
                ax.text(0.5, 0.5, f"pair {pair[0]}-{pair[1]}\n{text}", ha="center", va="center", wrap=True, fontsize=9)
                ax.axis("off")
            continue
        _views((top, bottom), [(xyz, SOURCE_COLOURS[col], f"pair {pair[0]}{pair[1]} ({len(xyz)})")], cameras, f"two-view {pair[0]}-{pair[1]}")
        top.set_title(f"two-view {pair[0]}-{pair[1]}: {text}", fontsize=9)
    return save_figure(plt, fig, path)


def plot_refinement(rec, path: Path) -> Path:
    """Initial and refined points together (Fig. 15), front and side, and the histogram of the
    reprojection errors before and after bundle adjustment."""
    r = rec.refinement
    plt, (fig, axes) = new_figure(1, 3, figsize=(18, 6))
    kept = r.kept
    init = rec.points.xyz[kept]
    _views(axes[:2], [(init, "#1f77b4", f"initial ({len(init)})"), (r.xyz[kept], "#d62728", "refined")], r.cameras, "initial and refined")
    hi = float(np.percentile(r.errors_before_px, 99)) if len(r.errors_before_px) else 1.0
    bins = np.linspace(0, max(hi, 3 * float(np.percentile(r.errors_after_px, 99))), 60)
    # One filled outline per histogram rather than a patch per bar: the same picture, fewer artists.
    axes[2].hist(np.clip(r.errors_before_px, 0, bins[-1]), bins=bins, alpha=0.6, histtype="stepfilled",
                 label=f"initial, RMS {r.initial_rms_px:.2f} px")
    axes[2].hist(np.clip(r.errors_after_px, 0, bins[-1]), bins=bins, alpha=0.6, histtype="stepfilled",
                 label=f"refined, RMS {r.final_rms_px:.2f} px")
    axes[2].set_xlabel("reprojection error per observation (px)")
    axes[2].set_ylabel("observations")
    axes[2].legend(loc="upper right")  # the errors pile up at the left
    axes[2].set_title(f"bundle adjustment: {r.iterations} iterations, {r.termination}", fontsize=10)
    return save_figure(plt, fig, path)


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


def write_html(path: Path, xyz: np.ndarray, colors, cameras, image_sizes, title: str = "threeview reconstruction", models=None) -> Path:
    """A single self-contained HTML file (plotly.js embedded): points in their colours and the
    camera frusta, each named with its focal length (and with ``models``, one (COLMAP model
    name, params) per camera, its model and params: the lens's distortion); rotate, zoom and
    hover in any browser, offline."""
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
        name = f"camera {k} (f={c.focal_length:.1f})"
        if models is not None:
            model, params = models[k]
            name = f"camera {k} ({model} {', '.join(f'{v:.4g}' for v in params)})"
        traces.append(dict(type="scatter3d", x=f[:, 0], y=f[:, 1], z=f[:, 2], mode="lines", name=name, line=dict(width=5)))
    # Camera 0's frame has y down: look from behind camera 0 with -y up.
    layout = dict(title=dict(text=title), scene=dict(aspectmode="data", camera=dict(up=dict(x=0, y=-1, z=0), eye=dict(x=0.4, y=-0.8, z=-1.8))),
                  margin=dict(l=0, r=0, t=40, b=0))
    # Written unvalidated: plotly's per-element validation of the colour strings took 0.6 s.
    html = pio.to_html(dict(data=traces, layout=layout), include_plotlyjs=True, full_html=True, validate=False)
    atomic_write_text(Path(path), html)
    return Path(path)
