"""plotting.py: min/max decimation keeps every extreme, the figures are written at a fixed size, no pyplot state."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.unit

pytest.importorskip("matplotlib")
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from PIL import Image  # noqa: E402  (matplotlib depends on pillow)

from bpe_quadrotor_ros.analysis import plotting  # noqa: E402


def _columns_of(t: np.ndarray, columns: int) -> np.ndarray:
    return np.minimum(((t - t[0]) / (t[-1] - t[0]) * columns).astype(int), columns - 1)


def test_decimation_keeps_first_last_and_every_column_extreme() -> None:
    rng = np.random.default_rng(1)
    t = np.linspace(0.0, 100.0, 50_001)
    y = rng.standard_normal(t.size)
    y[12_345], y[40_000] = 40.0, -40.0  # one-sample spike and dip
    td, yd = plotting.decimate_minmax(t, y, 300)
    assert td.size <= 4 * 300 and np.all(np.diff(td) > 0)
    assert (td[0], yd[0], td[-1], yd[-1]) == (t[0], y[0], t[-1], y[-1])
    assert yd.max() == 40.0 and yd.min() == -40.0
    full, kept = _columns_of(t, 300), _columns_of(td, 300)
    for c in range(300):
        assert yd[kept == c].min() == y[full == c].min() and yd[kept == c].max() == y[full == c].max()
    assert set(td) <= set(t)  # samples, not new points


def test_decimation_leaves_short_and_non_finite_series() -> None:
    t = np.linspace(0.0, 1.0, 100)
    y = np.sin(t)
    assert plotting.decimate_minmax(t, y, 50)[0].size == 100  # <= 4 samples per column
    t = np.linspace(0.0, 1.0, 10_000)
    y = np.sin(t)
    y[5] = np.nan  # a gap stays a gap
    assert plotting.decimate_minmax(t, y, 50)[1].size == 10_000
    flat = np.full(t.size, 1e-12)  # floored zeros: four samples per column at most, not all ties
    assert plotting.decimate_minmax(t, flat, 50)[0].size <= 200


@pytest.mark.slow
def test_decimated_plot_looks_like_the_full_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 600.0, 120_001)
    series = {2: np.abs(np.sin(t)) * np.exp(-t / 100) + 1e-4 * rng.random(t.size), 3: 0.5 + 0.01 * rng.random(t.size)}
    series[3][54_321] = 50.0
    plotting.plot_errors(tmp_path / "dec.png", t, series, "|e| [m]", "long series")
    monkeypatch.setattr(plotting, "decimate_minmax", lambda t, y, columns: (t, y))
    plotting.plot_errors(tmp_path / "full.png", t, series, "|e| [m]", "long series")
    a = np.asarray(Image.open(tmp_path / "dec.png").convert("L"), dtype=int)
    b = np.asarray(Image.open(tmp_path / "full.png").convert("L"), dtype=int)
    assert a.shape == b.shape
    assert np.mean(np.abs(a - b) > 64) < 0.005  # antialiasing only


def test_figures_written_at_fixed_size_without_pyplot(tmp_path: Path) -> None:
    t = np.linspace(0.0, 10.0, 201)
    p = np.zeros((t.size, 3, 3))
    p[:, :, 0] = np.sin(t)[:, None] + np.arange(3)
    p[:, :, 2] = -1.0 - 0.1 * t[:, None]
    err = {2: np.exp(-t), 3: np.zeros_like(t)}
    plotting.plot_paths_3d(tmp_path / "p.png", t, p, p + 0.1, [1, 2, 3], [(2, 1), (3, 2)], "paths")
    plotting.plot_errors(tmp_path / "e.png", t, err, "|e| [m]", "log errors")
    plotting.plot_errors(tmp_path / "l.png", t, err, "|e| [m]", "linear errors", log=False)
    plotting.plot_collision(tmp_path / "c.png", t, err, {2: 1 + t, 3: 2 + t}, "collision")
    sizes = {n: Image.open(tmp_path / f"{n}.png").size for n in "pelc"}
    assert sizes == {"p": (880, 715), "e": (880, 440), "l": (880, 440), "c": (880, 440)}
    # figures are not registered with pyplot (nothing to leak in a long-running report process)
    if "matplotlib.pyplot" in sys.modules:
        assert not sys.modules["matplotlib.pyplot"].get_fignums()


@pytest.mark.parametrize("log", [False, True])
def test_wide_tick_labels_widen_the_margins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, log: bool) -> None:
    # labels like 0.00015 / 104000 / 2x10^-3 (a log axis under a decade) must not push the axis labels off the image
    figures: list[Figure] = []
    make = plotting._figure

    def recorded(width_in: float, height_in: float) -> Figure:
        figures.append(make(width_in, height_in))
        return figures[-1]

    monkeypatch.setattr(plotting, "_figure", recorded)
    t = np.linspace(0.0, 10.0, 300)
    small = 4e-3 + 2e-3 * np.sin(t) if log else 2e-4 * np.sin(t)
    plotting.plot_errors(tmp_path / "e.png", t, {2: small}, "|e| [m]", "wide labels", log=log)
    plotting.plot_collision(tmp_path / "c.png", t, {2: 1.2e-4 * np.sin(t)}, {2: 99_999.0 + 1000.0 * t}, "wide")
    assert len(figures) == 2
    for fig in figures:
        assert isinstance(fig.canvas, FigureCanvasAgg)
        renderer = fig.canvas.get_renderer()
        width = fig.get_size_inches()[0] * fig.dpi
        for ax in fig.axes:
            box = ax.yaxis.get_tightbbox(renderer)  # tick labels and axis label
            assert box is not None and box.x0 >= 0.0 and box.x1 <= width, ax.get_ylabel()
            assert ax.yaxis.label.get_window_extent(renderer).x0 >= 0.0


def _recorded_figures(monkeypatch: pytest.MonkeyPatch) -> list[Figure]:
    figures: list[Figure] = []
    make = plotting._figure

    def recorded(width_in: float, height_in: float) -> Figure:
        figures.append(make(width_in, height_in))
        return figures[-1]

    monkeypatch.setattr(plotting, "_figure", recorded)
    return figures


def test_relative_error_figure_marks_the_window_and_its_rms(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Fig. 11: the edges' |p~_ij|, |v~_ij| on linear axes from 0, the leader beside them, the RMS window shaded and
    each curve's RMS over it in the legend."""
    figures = _recorded_figures(monkeypatch)
    t = np.linspace(0.0, 30.0, 3001)
    e21 = 0.02 + np.exp(-t)
    e31 = np.full(t.size, 0.05)
    plotting.plot_relative_errors(tmp_path / "r.png", [(2, 1, t, e21, 0.5 * e21), (3, 1, t, e31, None)],
                                  (1, t, 0.01 * np.ones_like(t), None), (10.0, 30.0), "relative")
    (fig,) = figures
    ax_p, ax_l = fig.axes[0], fig.axes[1]  # row 0: edges, leader
    labels = [text.get_text() for text in ax_p.get_legend().get_texts()]
    rms21 = float(np.sqrt(np.mean(e21[t >= 10.0] ** 2)))
    assert labels[0] == f"|p~_21| (RMS {rms21:.3g} m)" and labels[1] == "|p~_31| (RMS 0.05 m)"
    assert labels[2] == "RMS window 10-30 s"
    for ax in (ax_p, ax_l):
        assert ax.get_yscale() == "linear" and ax.get_ylim()[0] == 0.0
        (span,) = ax.patches  # the shaded window, in data coordinates along t
        assert span.get_x() == pytest.approx(10.0) and span.get_x() + span.get_width() == pytest.approx(30.0)
    assert [text.get_text() for text in ax_l.get_legend().get_texts()] == ["|p_1 - p_1*| (RMS 0.01 m)"]
    assert len(fig.axes) == 4  # a velocity row: edge 2-1 has one
    assert Image.open(tmp_path / "r.png").size == (1210, 671)


def test_side_by_side_shares_each_rows_axis(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The published law beside the corrected one: each row's y axis is shared across the columns (so cm and um
    read off one scale), a log row is logarithmic, and the knots are marked."""
    figures = _recorded_figures(monkeypatch)
    t = np.linspace(0.0, 80.0, 801)
    big, small = {2: 0.02 + np.exp(-t)}, {2: 1e-6 + np.exp(-t)}
    plotting.plot_side_by_side(tmp_path / "s.png", t, [("published", [big, big]), ("corrected", [small, small])],
                               [("|e| [m]", False), ("|e| [m] (log)", True)], "laws", marks=[40.0])
    (fig,) = figures
    axes = fig.axes
    assert len(axes) == 4
    (a0, b0), (a1, b1) = (axes[0], axes[1]), (axes[2], axes[3])
    assert a0.get_ylim() == b0.get_ylim() and a1.get_ylim() == b1.get_ylim()
    assert a0.get_yscale() == "linear" and a0.get_ylim()[0] == 0.0
    assert a1.get_yscale() == "log" and a1.get_ylim()[0] < 1e-6 < 0.02 < a1.get_ylim()[1]
    assert all(any(np.allclose(line.get_xdata(), 40.0) for line in ax.get_lines()) for ax in axes)
    assert [ax.get_title() for ax in (a0, b0)] == ["published", "corrected"]
