"""Figures like the paper's (Figs. 4-9): 3D paths with the sensing graph, error curves, collision term vs distance.

matplotlib with the Agg backend (files only, no screen). Inputs are NED; 3D plots show "up" as -z so the picture
reads naturally.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bpe_quadrotor_ros.control.validate import FloatArray  # noqa: E402


def _color(k: int) -> str:
    return f"C{k % 10}"


def plot_paths_3d(
    path: str | Path,
    t: FloatArray,
    p: FloatArray,
    p_star: FloatArray | None,
    ids: Sequence[int],
    edges: Sequence[tuple[int, int]],
    title: str,
    snapshots: int = 3,
) -> None:
    """3D paths (solid), desired paths (dashed), and the sensing graph drawn between agents at a few instants.

    Args:
        path: output PNG.
        t: (k,) times [s]; p: (k, n, 3) positions [m, NED]; p_star: (k, n, 3) desired positions or None.
        ids: agent ids of the n rows; edges: (follower, neighbour) id pairs; title: figure title.
        snapshots: number of instants (first, ..., last) where agents and graph edges are drawn.
    """
    row = {a: r for r, a in enumerate(ids)}
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")

    def xyz(q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return q[..., 0], q[..., 1], -q[..., 2]  # north, east, up

    for r, a in enumerate(ids):
        x, y, z = xyz(p[:, r])
        ax.plot(x, y, z, color=_color(r), lw=1.2, label=f"agent {a}" + (" (leader)" if r == 0 else ""))
        if p_star is not None:
            xs, ys, zs = xyz(p_star[:, r])
            ax.plot(xs, ys, zs, color=_color(r), lw=0.8, ls="--", alpha=0.8)
    k_snap = np.unique(np.linspace(0, len(t) - 1, max(2, snapshots)).astype(int))
    for ks in k_snap:
        for r in range(len(ids)):
            x, y, z = xyz(p[ks, r])
            ax.scatter([x], [y], [z], color=_color(r), s=25, marker="o" if ks else "^")
        for i, j in edges:
            a, b = p[ks, row[i]], p[ks, row[j]]
            ax.plot([a[0], b[0]], [a[1], b[1]], [-a[2], -b[2]], color="k", lw=0.7, alpha=0.6)
    ax.set_xlabel("north x [m]")
    ax.set_ylabel("east y [m]")
    ax.set_zlabel("up -z [m]")
    ax.set_title(
        title + f"\n(dashed: desired; black: sensing graph at t = {', '.join(f'{t[k]:.0f}' for k in k_snap)} s)"
    )
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, (a, y) in enumerate(series.items()):
        ax.plot(t, np.maximum(y, 1e-12) if log else y, color=_color(k + 1), lw=1.2, label=f"agent {a}")
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_collision(
    path: str | Path,
    t: FloatArray,
    term: Mapping[int, FloatArray],
    distance: Mapping[int, FloatArray],
    title: str,
) -> None:
    """Collision term against neighbour distance over time (the paper's Fig. 9), one panel pair per follower.

    Args:
        path: output PNG; t: (k,) [s]; term: follower id -> (k,) repulsive term |u_c| (or -u_c . g) [m/s^2];
        distance: follower id -> (k,) smallest neighbour distance [m]; title: figure title.
    """
    fig, ax1 = plt.subplots(figsize=(8, 4))
    ax2 = ax1.twinx()
    for k, a in enumerate(term):
        ax1.plot(t, term[a], color=_color(k + 1), lw=1.2, label=f"agent {a}: collision term")
        ax2.plot(t, distance[a], color=_color(k + 1), lw=0.9, ls="--", label=f"agent {a}: distance")
    ax1.set_xlabel("t [s]")
    ax1.set_ylabel("collision term [m/s^2] (solid)")
    ax2.set_ylabel("smallest neighbour distance [m] (dashed)")
    ax1.set_title(title)
    ax1.grid(True, alpha=0.3)
    h1, l1 = ax1.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax1.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
