"""The diagnosis report's scatter plots, drawn with matplotlib (the demo report's
plotting stack) as inline SVG with its text kept as text."""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = ["scatter_svg"]

Array = NDArray[np.float64]

_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple")


def _y_limits(ys: Array) -> tuple[float, float]:
    # The 0.1 % tails are left out so that a few outliers do not flatten the rest.
    if ys.size == 0:
        return 0.0, 1.0
    y0, y1 = float(np.quantile(ys, 0.001)), float(np.quantile(ys, 0.999))
    if y1 <= y0:
        y0, y1 = y0 - 1.0, y1 + 1.0
    pad = 0.05 * (y1 - y0)
    return y0 - pad, y1 + pad


def scatter_svg(
    series: Sequence[tuple[str, Array, Array]],
    x_label: str,
    y_label: str,
    title: str,
    width_in: float = 5.6,
    height_in: float = 3.2,
    max_points: int = 1500,
) -> str:
    """An inline SVG scatter plot of ``(label, x, y)`` series.

    Args:
        series: Label, x values and y values of each series (non-finite pairs dropped).
        x_label: The x axis's label, with its unit.
        y_label: The y axis's label, with its unit.
        title: The plot's title.
        width_in: Figure width, inches.
        height_in: Figure height, inches.
        max_points: Each series is subsampled to at most this many points (the same
            points on every run).

    Returns:
        An ``<svg>`` element to put in an HTML page.
    """
    import matplotlib
    from matplotlib.figure import Figure

    rng = np.random.default_rng(0)
    fig = Figure(figsize=(width_in, height_in))
    ax = fig.subplots()
    kept: list[Array] = []
    for i, (label, sx, sy) in enumerate(series):
        x, y = np.asarray(sx, dtype=float), np.asarray(sy, dtype=float)
        good = np.isfinite(x) & np.isfinite(y)
        x, y = x[good], y[good]
        if len(x) > max_points:
            pick = np.sort(rng.choice(len(x), max_points, replace=False))
            x, y = x[pick], y[pick]
        kept.append(y)
        colour = _COLOURS[i % len(_COLOURS)]
        ax.scatter(x, y, s=2, color=colour, alpha=0.55, linewidths=0, label=label)
    ax.set_ylim(*_y_limits(np.concatenate(kept) if kept else np.zeros(0)))
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, markerscale=4)
    fig.tight_layout()
    buf = io.StringIO()
    # Text as text (searchable, smaller) and fixed ids: the same data gives the same file.
    with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "hricell"}):
        fig.savefig(buf, format="svg", metadata={"Date": None})
    text = buf.getvalue()
    return text[text.index("<svg") :]
