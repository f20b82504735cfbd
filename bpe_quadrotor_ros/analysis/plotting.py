"""Figures like the paper's (Figs. 4-7 and 10-12): 3D paths with the sensing graph, error curves, collision term.

The flight report (:mod:`~bpe_quadrotor_ros.flight.report`) draws the experiment's: :func:`plot_paths_3d` with the
formation at chosen instants (Fig. 10), :func:`plot_relative_errors` (Fig. 11: ``|p~_ij|``, ``|v~_ij|`` per sensing
edge and the leader's own error), :func:`plot_error_panels` (absolute position and velocity error norms) and
:func:`plot_collision_pairs` (Fig. 12: ``-u_i^c . g_ij`` and ``d_ij`` per sensing edge). The simulate command draws
Figs. 4-7's error curves with :func:`plot_errors` and, with ``--law as_published``, the published law beside the
corrected one with :func:`plot_side_by_side`.

matplotlib with the Agg backend (files only, no screen): figures are ``matplotlib.figure.Figure`` objects drawn on
an explicit Agg canvas (no pyplot state, nothing to close). Inputs are NED; 3D plots show "up" as -z so the picture
reads naturally.

Speed: the margins are fixed in inches, widened only when a y axis's tick labels need it (no
``tight_layout``, which lays out every tick of the figure and draws it twice), and long time series are decimated
to the first, last, smallest and largest sample of each pixel column (M4), which draws the same line as all
samples (every extreme is kept).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from bpe_quadrotor_ros.control.validate import FloatArray  # noqa: E402

DPI = 110
# Fixed margins [in] of the 2D time plots: room for log tick labels (10^-12), the axis labels and the title.
_LEFT_IN, _RIGHT_IN, _BOTTOM_IN, _TOP_IN = 0.85, 0.15, 0.55, 0.4
_TWIN_RIGHT_IN = 0.85  # right axis of the collision plot: tick labels and its label


def _color(k: int) -> str:
    return f"C{k % 10}"


def _figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _margins(fig: Figure, left: float, right: float, bottom: float, top: float) -> None:
    """Subplot margins given in inches (stable whatever the figure size)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1.0 - right / w, bottom=bottom / h, top=1.0 - top / h)


def _fit_y(fig: Figure, left: Axes, right: Axes | None = None) -> None:
    """Widen the fixed side margins when a y axis has wide tick labels (0.00015, 104000, 2x10^-3 on a log axis).

    Only the y axes are measured (cheap, unlike ``tight_layout``, which lays out the whole figure, tick by tick,
    and draws it once more): their tick labels depend on the axes height, not its width, so one measure is exact.
    """
    canvas = fig.canvas
    assert isinstance(canvas, FigureCanvasAgg)  # set by _figure
    renderer = canvas.get_renderer()
    width_px = fig.get_size_inches()[0] * fig.dpi
    pad = 0.08 * fig.dpi  # [px] between an axis label and the figure edge
    box = left.get_position()
    x0, x1 = box.x0, box.x1
    need = left.yaxis.get_tightbbox(renderer)
    if need is not None:
        x0 = max(x0, box.x0 + (pad - need.x0) / width_px)
    if right is not None and (need := right.yaxis.get_tightbbox(renderer)) is not None:
        x1 = min(x1, box.x1 - (need.x1 - (width_px - pad)) / width_px)
    if (x0, x1) != (box.x0, box.x1):
        fig.subplots_adjust(left=x0, right=x1)


def _columns(fig: Figure, ax: Axes) -> int:
    """Width of the axes in pixels at the saving resolution."""
    return max(1, int(np.ceil(ax.get_position().width * fig.get_size_inches()[0] * DPI)))


def decimate_minmax(t: FloatArray, y: FloatArray, columns: int) -> tuple[FloatArray, FloatArray]:
    """Keep, of each of ``columns`` equal spans of t, the first, last, smallest and largest sample (M4 decimation).

    A line through the kept samples (in time order) covers the same pixels as one through all of them: every
    minimum and maximum survives, so no spike or dip is lost. Short series (at most 4 samples per column) and series
    with non-finite values (gaps must stay gaps) are returned unchanged.

    Args:
        t: (k,) non-decreasing times; y: (k,) values; columns: number of pixel columns of the plot.
    Returns:
        (t, y) of the kept samples, in time order.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    n = t.size
    if n <= 4 * columns or columns < 1 or not (np.all(np.isfinite(y)) and np.all(np.isfinite(t))):
        return t, y
    span = t[-1] - t[0]
    if span <= 0.0 or np.any(np.diff(t) < 0.0):
        return t, y
    col = np.minimum(((t - t[0]) / span * columns).astype(np.int64), columns - 1)
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
    group = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, n]))  # column rank of each sample
    keep = [starts, np.r_[starts[1:], n] - 1]  # first and last of each column
    for reduce in (np.minimum, np.maximum):
        hit = np.flatnonzero(y == reduce.reduceat(y, starts)[group])  # samples at their column's extreme ...
        keep.append(hit[np.r_[True, group[hit][1:] != group[hit][:-1]]])  # ... the first of each column
    kept = np.unique(np.concatenate(keep))  # sorted: time order
    return t[kept], y[kept]


def plot_paths_3d(
    path: str | Path,
    t: FloatArray,
    p: FloatArray,
    p_star: FloatArray | None,
    ids: Sequence[int],
    edges: Sequence[tuple[int, int]],
    title: str,
    snapshots: int = 3,
    snapshot_times: Sequence[float] | None = None,
    lw: float = 1.2,
    elev: float = 30.0,
    azim: float = -60.0,
) -> None:
    """3D paths (solid), desired paths (dashed), and the formation with its sensing graph at a few instants.

    At each instant every agent is a marker (open at the first instant, filled after, as in the paper's figures)
    joined to its neighbours by black lines, and the instant's time is written beside the leader. Where the
    positions start before the first instant (a take-off from the floor), the first sample is marked with an x.

    Args:
        path: output PNG.
        t: (k,) times [s]; p: (k, n, 3) positions [m, NED]; p_star: (k, n, 3) desired positions or None (NaN rows
            are not drawn).
        ids: agent ids of the n rows; edges: (follower, neighbour) id pairs; title: figure title.
        snapshots: number of instants (first, ..., last) where the formation is drawn, if ``snapshot_times`` is None.
        snapshot_times: the instants [s] (each drawn at the nearest sample).
        lw: width of the flown paths (thinner for long flights that loop many times).
        elev, azim: the viewing angles [deg] (matplotlib's; the defaults are its own).
    """
    row = {a: r for r, a in enumerate(ids)}
    fig = _figure(8, 6.5)
    fig.subplots_adjust(left=0.02, right=0.96, bottom=0.03, top=0.9)
    # Drawn in call order (no depth sorting), so the formation instants stay on top of the paths that loop round.
    ax = fig.add_subplot(projection="3d", computed_zorder=False)

    def xyz(q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return q[..., 0], q[..., 1], -q[..., 2]  # north, east, up

    for r, a in enumerate(ids):
        x, y, z = xyz(p[:, r])
        ax.plot(x, y, z, color=_color(r), lw=lw, alpha=0.85, label=f"agent {a}" + (" (leader)" if r == 0 else ""))
        if p_star is not None:
            xs, ys, zs = xyz(p_star[:, r])
            ax.plot(xs, ys, zs, color=_color(r), lw=0.7, ls="--", alpha=0.6)
    if snapshot_times is None:
        k_snap = np.unique(np.linspace(0, len(t) - 1, max(2, snapshots)).astype(int))
    else:
        k_snap = np.unique([int(np.argmin(np.abs(t - ts))) for ts in snapshot_times])
    if k_snap.size and k_snap[0] > 0:  # the path starts before the first instant: where it starts (the spawn)
        for r in range(len(ids)):
            x, y, z = xyz(p[0, r])
            ax.scatter([x], [y], [z], color=_color(r), s=40, marker="x", linewidths=1.5, zorder=5)
    for n_snap, ks in enumerate(k_snap):
        for i, j in edges:
            a, b = p[ks, row[i]], p[ks, row[j]]
            ax.plot([a[0], b[0]], [a[1], b[1]], [-a[2], -b[2]], color="k", lw=1.0, alpha=0.9, zorder=5)
        for r in range(len(ids)):
            x, y, z = xyz(p[ks, r])
            face = "none" if n_snap == 0 else _color(r)
            ax.scatter([x], [y], [z], s=45, marker="o", facecolors=face, edgecolors=_color(r), linewidths=1.5,
                       depthshade=False, zorder=6)
        x, y, z = xyz(p[ks, 0])
        ax.text(float(x), float(y), float(z) + 0.15, f"t = {t[ks]:.0f} s", fontsize=8, ha="center", zorder=10,
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})
    finite = p[np.all(np.isfinite(p), axis=-1)]
    if finite.size:  # metres the same length on every axis, so circles look round
        span = np.maximum(np.ptp(finite, axis=0), 0.5)
        ax.set_box_aspect((float(span[0]), float(span[1]), float(span[2])))
    ax.set_xlabel("north x [m]")
    ax.set_ylabel("east y [m]")
    ax.zaxis.set_rotate_label(False)  # else it reads mirrored from some viewing angles
    ax.set_zlabel("up -z [m]", rotation=90)
    ax.set_title(
        title + f"\n(solid: flown; dashed: desired; x: start on the floor; circles and black lines: the formation "
        f"and its sensing graph\nat t = {', '.join(f'{t[k]:.0f}' for k in k_snap)} s, open at the first)", fontsize=10
    )
    ax.view_init(elev=elev, azim=azim)
    ax.legend(loc="upper left", fontsize=8)
    fig.savefig(path, dpi=DPI)


# More curves than this in one time plot (a large formation): they are drawn as one LineCollection (one
# artist, where 47 lines and their 47-entry legend took most of a second per figure), in cycled colours, without a
# per-agent legend (it would cover the plot); the agent largest at the end is drawn on top in black and named.
MANY_SERIES = 12


def _line_collection(
    ax: Axes, t: FloatArray, series: Mapping[int, FloatArray], cols: int, lw: float, ls: str = "-"
) -> int:
    """Draw every series as one collection (decimated); return the id of the one largest over the last tenth."""
    segs = [np.column_stack(decimate_minmax(t, y, cols)) for y in series.values()]
    ax.add_collection(LineCollection(segs, colors=[_color(k + 1) for k in range(len(segs))], linewidths=lw,
                                     linestyles=ls, alpha=0.8))
    ax.autoscale_view()
    tail = max(1, len(t) // 10)
    return max(series, key=lambda a: float(np.nanmax(series[a][-tail:])))


def plot_errors(
    path: str | Path,
    t: FloatArray,
    series: Mapping[int, FloatArray],
    ylabel: str,
    title: str,
    log: bool = True,
) -> None:
    """One curve per agent id of an error over time (log scale by default, like the paper's error plots).

    Args:
        path: output PNG; t: (k,) times [s]; series: agent id -> (k,) values; ylabel, title: labels.
        log: logarithmic y axis (values are floored at 1e-12 so zeros stay visible).
    """
    fig = _figure(8, 4)
    _margins(fig, _LEFT_IN, _RIGHT_IN, _BOTTOM_IN, _TOP_IN)
    ax = fig.add_subplot()
    cols = _columns(fig, ax)
    if len(series) > MANY_SERIES:
        ys = {a: np.maximum(y, 1e-12) if log else y for a, y in series.items()}
        worst = _line_collection(ax, t, ys, cols, lw=0.8)
        ax.plot(*decimate_minmax(t, ys[worst], cols), color="k", lw=1.2,
                label=f"agent {worst}, the largest at the end ({len(series)} agents, colours cycle)")
    for k, (a, y) in enumerate(series.items() if len(series) <= MANY_SERIES else ()):
        td, yd = decimate_minmax(t, np.maximum(y, 1e-12) if log else y, cols)
        ax.plot(td, yd, color=_color(k + 1), lw=1.2, label=f"agent {a}")
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    _fit_y(fig, ax)
    fig.savefig(path, dpi=DPI)


def plot_collision(
    path: str | Path,
    t: FloatArray,
    term: Mapping[int, FloatArray],
    distance: Mapping[int, FloatArray],
    title: str,
) -> None:
    """Collision term against neighbour distance over time (the paper's Fig. 12), one panel pair per follower.

    Args:
        path: output PNG; t: (k,) [s]; term: follower id -> (k,) repulsive term |u_c| (or -u_c . g) [m/s^2];
        distance: follower id -> (k,) smallest neighbour distance [m]; title: figure title.
    """
    fig = _figure(8, 4)
    _margins(fig, _LEFT_IN, _TWIN_RIGHT_IN, _BOTTOM_IN, _TOP_IN)
    ax1 = fig.add_subplot()
    ax2 = ax1.twinx()
    cols = _columns(fig, ax1)
    if len(term) > MANY_SERIES:
        worst = _line_collection(ax1, t, term, cols, lw=0.8)
        _line_collection(ax2, t, distance, cols, lw=0.6, ls="--")
        ax1.plot(*decimate_minmax(t, term[worst], cols), color="k", lw=1.2,
                 label=f"agent {worst}: collision term, the largest at the end ({len(term)} agents, colours cycle)")
    for k, a in enumerate(term if len(term) <= MANY_SERIES else ()):
        ax1.plot(*decimate_minmax(t, term[a], cols), color=_color(k + 1), lw=1.2, label=f"agent {a}: collision term")
        ax2.plot(*decimate_minmax(t, distance[a], cols), color=_color(k + 1), lw=0.9, ls="--",
                 label=f"agent {a}: distance")
    ax1.set_xlabel("t [s]")
    ax1.set_ylabel("collision term [m/s^2] (solid)")
    ax2.set_ylabel("smallest neighbour distance [m] (dashed)")
    ax1.set_title(title)
    ax1.grid(True, alpha=0.3)
    h1, l1 = ax1.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax1.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper right")
    _fit_y(fig, ax1, ax2)
    fig.savefig(path, dpi=DPI)


def plot_error_panels(
    path: str | Path,
    t: FloatArray,
    panels: Sequence[tuple[str, Mapping[int, FloatArray]]],
    title: str,
    log: bool = True,
) -> None:
    """Stacked error plots over a shared time axis, one curve per agent id (the paper's error figure).

    Args:
        path: output PNG; t: (k,) times [s].
        panels: (y label with unit, agent id -> (k,) values) per panel, top to bottom; e.g. position and velocity
            error norms.
        title: figure title; log: logarithmic y axes (values floored at 1e-12 so zeros stay visible).
    """
    fig = _figure(8, 2.0 + 2.2 * len(panels))
    _margins(fig, _LEFT_IN, _RIGHT_IN, _BOTTOM_IN, _TOP_IN)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    fig.subplots_adjust(hspace=0.12)
    cols = _columns(fig, axes[0])
    for ax, (ylabel, series) in zip(axes, panels, strict=True):
        for a, y in series.items():
            yy = np.maximum(y, 1e-12) if log else y
            ax.plot(*decimate_minmax(t, yy, cols), color=_color(a - 1), lw=1.0, label=f"agent {a}")
        if log:
            ax.set_yscale("log")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t - t0 [s] (formation time)")
    axes[0].set_title(title)
    _fit_y(fig, axes[0])
    fig.savefig(path, dpi=DPI)


def plot_collision_pairs(
    path: str | Path,
    pairs: Sequence[tuple[int, int, FloatArray, FloatArray, FloatArray]],
    eps1: float,
    title: str,
    window_s: float | None = None,
) -> None:
    """The paper's Fig. 12: per sensing edge, the collision term along the bearing and the gap over time.

    One panel per edge: ``-u_i^c . g_ij`` [m/s^2] (solid, left axis) and ``d_ij = |p_ij| - r`` [m] (dashed, right
    axis), the threshold ``d_ij = eps1`` below which the term acts (dotted), and the spans inside it shaded.

    Args:
        path: output PNG.
        pairs: (follower i, neighbour j, t (k,) [s], projection (k,) [m/s^2], gap (k,) [m]) per edge i -> j; the
            curve has follower i's colour (agent a is colour a - 1, as in the other figures).
        eps1: the collision threshold [m] on the gap; title: figure title.
        window_s: draw only t <= window_s [s] (the initial convergence); None: everything.
    """
    n = max(1, len(pairs))
    fig = _figure(8, 1.3 + 1.9 * n)
    _margins(fig, _LEFT_IN, _TWIN_RIGHT_IN, _BOTTOM_IN, _TOP_IN)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    fig.subplots_adjust(hspace=0.15)
    cols = _columns(fig, axes[0])
    twins = []
    for ax, (i, j, t, proj, gap) in zip(axes, pairs, strict=False):
        m = np.ones(t.shape, dtype=bool) if window_s is None else t <= window_s
        t, proj, gap = t[m], proj[m], gap[m]
        ax.plot(*decimate_minmax(t, proj, cols), color=_color(i - 1), lw=1.2,
                label=f"{i} -> {j}: -u_{i}^c . g_{i}{j} (+: away from {j})")
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax2 = ax.twinx()
        twins.append(ax2)
        ax2.plot(*decimate_minmax(t, gap, cols), color="k", lw=0.9, ls="--", label=f"d_{i}{j} = |p_{i}{j}| - r")
        ax2.axhline(eps1, color="tab:red", lw=0.9, ls=":", label=f"eps1 = {eps1:g} m (term acts below)")
        inside = gap < eps1
        if inside.any():
            ax.fill_between(t, 0.0, 1.0, where=inside, color="tab:red", alpha=0.08, lw=0.0,
                            transform=ax.get_xaxis_transform())
        ax2.set_ylim(bottom=min(0.0, float(np.nanmin(gap)) if gap.size else 0.0))
        ax.set_ylabel(f"-u_{i}^c . g_{i}{j} [m/s^2]")
        ax2.set_ylabel(f"d_{i}{j} [m]")
        ax.grid(True, alpha=0.3)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="lower right")
    axes[-1].set_xlabel("t - t0 [s] (formation time)")
    axes[0].set_title(title)
    _fit_y(fig, axes[0], twins[0] if twins else None)
    fig.savefig(path, dpi=DPI)


def plot_side_by_side(
    path: str | Path,
    t: FloatArray,
    columns: Sequence[tuple[str, Sequence[Mapping[int, FloatArray]]]],
    rows: Sequence[tuple[str, bool]],
    title: str,
    marks: Sequence[float] = (),
) -> None:
    """Columns of stacked error panels over one time axis, each row's y axis shared across the columns, one curve
    per agent id (e.g. the paper's published law beside the corrected one).

    Args:
        path: output PNG; t: (k,) times [s].
        columns: (column title, one agent id -> (k,) values mapping per row) per column, left to right.
        rows: (y label with unit, logarithmic) per row, top to bottom; a log row floors values at 1e-12 and a
            linear one starts at 0 (error norms).
        title: figure title; marks: times [s] drawn as dashed vertical lines (trajectory knots).
    """
    n_rows, n_cols = len(rows), max(1, len(columns))
    fig = _figure(5.0 * n_cols + 0.8, 1.2 + 2.1 * n_rows)
    _margins(fig, _LEFT_IN, _RIGHT_IN, _BOTTOM_IN, _TOP_IN + 0.25)
    axes = fig.subplots(n_rows, n_cols, sharex=True, sharey="row", squeeze=False)
    fig.subplots_adjust(hspace=0.12, wspace=0.06)
    cols = _columns(fig, axes[0, 0])
    for c, (col_title, panels) in enumerate(columns):
        for r, ((ylabel, log), series) in enumerate(zip(rows, panels, strict=True)):
            ax = axes[r, c]
            for a, y in series.items():
                yy = np.maximum(y, 1e-12) if log else y
                ax.plot(*decimate_minmax(t, yy, cols), color=_color(a - 1), lw=1.1, label=f"agent {a}")
            for m in marks:
                ax.axvline(m, color="k", lw=0.7, ls="--")
            if log:
                ax.set_yscale("log")
            else:
                ax.set_ylim(bottom=0.0)
            ax.grid(True, which="both", alpha=0.3)
            if c == 0:
                ax.set_ylabel(ylabel)
            if r == 0:
                ax.set_title(col_title, fontsize=9)
                ax.legend(fontsize=8, loc="upper right")
        axes[-1, c].set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10, y=1.0 - 0.12 / fig.get_size_inches()[1])
    _fit_y(fig, axes[0, 0])
    fig.savefig(path, dpi=DPI)


# Edge curves of the relative-error figure: their own colours (an edge is not an agent); the leader's curve is black.
_EDGE_COLORS = ("tab:blue", "tab:orange", "gold", "tab:purple", "tab:green", "tab:brown", "tab:pink", "tab:cyan")


def plot_relative_errors(
    path: str | Path,
    edges: Sequence[tuple[int, int, FloatArray, FloatArray, FloatArray | None]],
    leader: tuple[int, FloatArray, FloatArray, FloatArray | None],
    rms_window: tuple[float, float],
    title: str,
) -> None:
    """The paper's Fig. 11: per sensing edge i -> j the relative errors ``|p~_ij|`` and ``|v~_ij|`` over time on
    linear axes, and beside them the leader's own tracking error; the RMS window shaded and each curve's RMS over
    it in the legend (on a linear axis a converged error of millimetres is not readable off the curve).

    Args:
        path: output PNG.
        edges: (follower i, neighbour j, t (k,) [s], |p~_ij| (k,) [m], |v~_ij| (k,) [m/s] or None) per edge.
        leader: (leader id, t (m,) [s], |p_1 - p_1*| (m,) [m], |v_1 - v_1*| (m,) [m/s] or None).
        rms_window: (start, end) [s] of the window the summary's RMS figures are taken over.
        title: figure title.
    """
    with_v = any(e[4] is not None for e in edges) or leader[3] is not None
    n_rows = 2 if with_v else 1
    fig = _figure(11, 1.3 + 2.4 * n_rows)
    _margins(fig, _LEFT_IN, _RIGHT_IN, _BOTTOM_IN, _TOP_IN + 0.2)
    axes = fig.subplots(n_rows, 2, sharex=True, squeeze=False, gridspec_kw={"width_ratios": [2.2, 1.0]})
    fig.subplots_adjust(hspace=0.12, wspace=0.22)
    cols = _columns(fig, axes[0, 0])
    lid, lt, lp, lv = leader

    def rms(t: FloatArray, y: FloatArray, unit: str) -> str:
        w = y[(t >= rms_window[0]) & (t <= rms_window[1])]
        return f" (RMS {np.sqrt(np.mean(w**2)):.3g} {unit})" if w.size else ""

    for r in range(n_rows):
        unit = "m" if r == 0 else "m/s"
        ax, bx = axes[r]
        for k, (i, j, t, pe, ve) in enumerate(edges):
            y = pe if r == 0 else ve
            if y is not None:
                sub = "" if i < 10 and j < 10 else ","  # p~_21 reads as the paper's; p~_12,3 for two-digit ids
                ax.plot(*decimate_minmax(t, y, cols), color=_EDGE_COLORS[k % len(_EDGE_COLORS)], lw=1.0,
                        label=f"|{'p' if r == 0 else 'v'}~_{i}{sub}{j}|{rms(t, y, unit)}")
        y = lp if r == 0 else lv
        if y is not None:
            bx.plot(*decimate_minmax(lt, y, cols), color="k", lw=1.0,
                    label=f"|{'p' if r == 0 else 'v'}_{lid} - {'p' if r == 0 else 'v'}_{lid}*|{rms(lt, y, unit)}")
        for a in (ax, bx):
            a.axvspan(rms_window[0], rms_window[1], color="0.85", alpha=0.5, lw=0.0,
                      label=f"RMS window {rms_window[0]:g}-{rms_window[1]:g} s" if a is ax else None)
            a.set_ylim(bottom=0.0)
            a.grid(True, alpha=0.3)
            if a.get_legend_handles_labels()[0]:  # the leader's velocity panel is empty without its twist
                a.legend(fontsize=8, loc="upper right")
        ax.set_ylabel("|p~_ij| [m]" if r == 0 else "|v~_ij| [m/s]")
        bx.set_ylabel(f"|p_{lid} - p_{lid}*| [m]" if r == 0 else f"|v_{lid} - v_{lid}*| [m/s]")
    axes[0, 0].set_title("relative errors per sensing edge i -> j: p~_ij = (p_j - p_i) - (p_j* - p_i*)", fontsize=9)
    axes[0, 1].set_title(f"leader {lid}: its own tracking error", fontsize=9)
    for a in axes[-1]:
        a.set_xlabel("t - t0 [s] (formation time)")
    fig.suptitle(title, fontsize=10, y=1.0 - 0.1 / fig.get_size_inches()[1])
    _fit_y(fig, axes[0, 0])
    fig.savefig(path, dpi=DPI)
