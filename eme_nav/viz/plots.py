"""Plots people look at: coverage over an episode, coverage over training, estimates with their
confidence intervals (matplotlib, PNG); ``save_figure`` writes them and the map and view figures."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402


def plot_curves(
    curves: dict[str, np.ndarray],
    out: str | Path,
    xlabel: str,
    ylabel: str,
    title: str,
    x: dict[str, np.ndarray] | None = None,
    runs: str = "runs",
) -> Path:
    """``curves_figure`` as a PNG."""
    return save_figure(curves_figure(curves, xlabel, ylabel, title, x, runs), out)


def curves_figure(
    curves: dict[str, np.ndarray],
    xlabel: str,
    ylabel: str,
    title: str,
    x: dict[str, np.ndarray] | None = None,
    runs: str = "runs",
) -> Figure:
    """One line per label; a 2-D array is (runs, points) and is drawn as its mean with a ± 1 std band.
    When a band is drawn the legend gets an entry saying so, ``runs`` naming what the rows are
    ("episodes", "seeds"), so the shading is never left to guess."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110, layout="tight")
    banded = []
    for label, values in curves.items():
        values = np.atleast_2d(np.asarray(values, float))
        xs = np.arange(values.shape[1]) if x is None else np.asarray(x[label])
        mean, std = np.nanmean(values, 0), np.nanstd(values, 0)
        (line,) = ax.plot(xs, mean, label=label, lw=1.8)
        if values.shape[0] > 1:
            ax.fill_between(xs, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
            banded.append(values.shape[0])
    count = f"{banded[0]} " if len(set(banded)) == 1 else ""
    band = f"line: mean, band: ± 1 std over {count}{runs}"
    extra = [Patch(color="gray", alpha=0.3, lw=0, label=band)] if banded else []
    return _dress(fig, ax, xlabel, ylabel, title, extra=extra)


def plot_bars(values: dict[str, tuple[float, float]], out: str | Path, ylabel: str, title: str) -> Path:
    """Bars of mean ± std, one per label, in the given order."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110, layout="tight")
    labels = list(values)
    means = [values[k][0] for k in labels]
    stds = [values[k][1] for k in labels]
    ax.bar(range(len(labels)), means, yerr=stds, capsize=4, color=plt.cm.tab10(np.arange(len(labels)) % 10))
    ax.set_xticks(range(len(labels)), labels, rotation=20, ha="right")
    return save_figure(_dress(fig, ax, None, ylabel, title, grid="y", legend=False), out)


def plot_grouped_bars(
    panels: dict[str, dict[str, dict[str, float]]], out: str | Path, ylabel: str, title: str, line: float | None = None
) -> Path:
    """Panels side by side (sharing the y axis), each with one group of bars per label (its keys side by side, one
    colour each, in the legend); NaN: no bar; ``line``: a dashed reference level."""
    keys = list(dict.fromkeys(k for groups in panels.values() for g in groups.values() for k in g))
    colours = dict(zip(keys, _colours(len(keys))))
    widest = max(len(g) for g in panels.values())
    fig, axes = plt.subplots(1, len(panels), figsize=(max(4.0, 1.1 * widest + 1.2) * len(panels), 4.6), dpi=110,
                             sharey=True, layout="tight", squeeze=False)  # fmt: skip
    width = 0.8 / max(len(keys), 1)
    for ax, (name, groups) in zip(axes[0], panels.items()):
        labels = list(groups)
        for j, key in enumerate(keys):
            values = [groups[label].get(key, np.nan) for label in labels]
            offset = np.arange(len(labels)) + (j - (len(keys) - 1) / 2) * width
            ax.bar(offset, values, width, color=colours[key], label=key)
        if line is not None:
            ax.axhline(line, color="0.3", linestyle="--", linewidth=1)
        ax.set_xticks(range(len(labels)), labels, fontsize="small", rotation=30, ha="right")
        ax.set_title(name, fontsize="medium")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel(ylabel)
    axes[0][-1].legend(fontsize="small")
    fig.suptitle(title)
    return save_figure(fig, out)


LEGEND_INSIDE = 5  # legends with more entries go beside the axes
Interval = tuple[float, float, float]  # a point estimate, the low and high ends of its interval


def plot_intervals(
    series: dict[str, dict[str, Interval]], out: str | Path, ylabel: str, title: str, reference: float | None = None
) -> Path:
    """Point estimates with their confidence intervals as whiskers: one column per label (in
    first-seen order), the series side by side within it. ``reference`` draws a dashed line
    (0.5 for a probability of improvement: no better, no worse)."""
    labels = list(dict.fromkeys(label for values in series.values() for label in values))
    fig, ax = plt.subplots(figsize=(max(6.4, 0.6 * len(labels) + 2), 4.0), dpi=110, layout="tight")
    width = 0.6 / len(series)
    for k, (name, values) in enumerate(series.items()):
        xs = np.array([labels.index(label) for label in values]) + (k - (len(series) - 1) / 2) * width
        point, low, high = np.array(list(values.values()), float).reshape(-1, 3).T
        ax.errorbar(xs, point, yerr=np.maximum(0, [point - low, high - point]), fmt="o", capsize=3, label=name)
    if reference is not None:
        ax.axhline(reference, color="gray", ls="--", lw=1, label=f"{reference:g}")
    ax.set_xticks(range(len(labels)), labels, rotation=20, ha="right")
    ax.set_xlim(-0.6, len(labels) - 0.4)
    return save_figure(_dress(fig, ax, None, ylabel, title, grid="y"), out)


def plot_interval_curves(
    curves: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    out: str | Path,
    xlabel: str,
    ylabel: str,
    title: str,
    flat: dict[str, Interval] | None = None,
) -> Path:
    """``interval_curves_figure`` as a PNG."""
    return save_figure(interval_curves_figure(curves, xlabel, ylabel, title, flat), out)


def interval_curves_figure(
    curves: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    xlabel: str,
    ylabel: str,
    title: str,
    flat: dict[str, Interval] | None = None,
) -> Figure:
    """One line per label, ``(x, point, low, high)``, its interval shaded; ``flat`` labels (agents
    that do not learn) are black or grey horizontal lines, each its own dash, with their interval as
    a band; the learners' colours leave the greys out, so no learner is drawn like a reference."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110, layout="tight")
    colours = _colours(len(curves))
    for k, (label, (xs, point, low, high)) in enumerate(curves.items()):
        colour = colours[k % len(colours)]
        ax.plot(xs, point, marker="o", ms=3, lw=1.8, color=colour, label=label)
        ax.fill_between(xs, low, high, color=colour, alpha=0.15, lw=0)
    for k, (label, (value, value_low, value_high)) in enumerate((flat or {}).items()):
        grey = str(0.45 * (k % 2))  # black, mid grey, black, ...
        ax.axhline(value, color=grey, ls=("--", ":", "-.")[k % 3], lw=1.4, label=label)
        ax.axhspan(value_low, value_high, color=grey, alpha=0.1, lw=0)
    return _dress(fig, ax, xlabel, ylabel, title)


def _colours(n: int) -> list[tuple]:
    """Distinct colours without tab10's / tab20's greys (kept for reference agents)."""
    greys = (7,) if n <= 9 else (14, 15)
    # matplotlib's stubs type the named colormaps as Colormap; tab10 and tab20 are ListedColormaps with ``colors``
    palette = plt.cm.tab10.colors if n <= 9 else plt.cm.tab20.colors  # type: ignore[attr-defined]
    return [c for k, c in enumerate(palette) if k not in greys]


def _dress(
    fig: Figure,
    ax,
    xlabel: str | None,
    ylabel: str,
    title: str,
    grid: str = "both",
    legend: bool = True,
    extra: Sequence[Patch] = (),
) -> Figure:
    """Axis labels, title, grid and legend (``extra``: entries explaining what no artist is labelled
    with, such as a band)."""
    if xlabel is not None:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(axis=grid, alpha=0.3)
    if legend:
        handles = ax.get_legend_handles_labels()[0] + list(extra)
        if len(handles) > LEGEND_INSIDE:  # beside the axes, where it hides no data
            fig.set_figwidth(fig.get_figwidth() + 1.8)
            ax.legend(
                handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize="small"
            )
        else:
            ax.legend(handles=handles)
    return fig


def save_figure(fig: Figure, out: str | Path) -> Path:
    """Write the figure as PNG atomically (temporary file, then rename; its folder made if missing)
    and free it. It is saved at its own size and dpi, so an artist measured after the figure was
    drawn (``FigureCanvasAgg(fig).draw()``) sits at the same pixels in the file."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(out)
    return out
