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
