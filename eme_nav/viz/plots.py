"""Plots people look at: coverage over an episode, coverage over training (matplotlib, PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_curves(curves: dict[str, np.ndarray], out: str | Path, xlabel: str, ylabel: str, title: str,
                x: dict[str, np.ndarray] | None = None) -> Path:
    """One line per label; a 2-D array is (runs, points) and is drawn as mean ± std shading."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    for label, values in curves.items():
        values = np.atleast_2d(np.asarray(values, float))
        xs = np.arange(values.shape[1]) if x is None else np.asarray(x[label])
        mean, std = np.nanmean(values, 0), np.nanstd(values, 0)
        (line,) = ax.plot(xs, mean, label=label, lw=1.8)
        if values.shape[0] > 1:
            ax.fill_between(xs, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, out)


def plot_bars(values: dict[str, tuple[float, float]], out: str | Path, ylabel: str, title: str) -> Path:
    """Bars of mean ± std, one per label, in the given order."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    labels = list(values)
    means = [values[k][0] for k in labels]
    stds = [values[k][1] for k in labels]
    ax.bar(range(len(labels)), means, yerr=stds, capsize=4, color=plt.cm.tab10(np.arange(len(labels)) % 10))
    ax.set_xticks(range(len(labels)), labels, rotation=20, ha="right")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, out)


def _save(fig, out: Path) -> Path:
    """Write the figure atomically (temporary file, then rename) and free it."""
    fig.tight_layout()
    tmp = out.with_name(out.name + ".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(out)
    return out
