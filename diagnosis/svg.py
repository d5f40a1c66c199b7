"""A small scatter-plot helper that writes inline SVG (no plotting library)."""

from __future__ import annotations

import html
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = ["scatter_svg"]

Array = NDArray[np.float64]

_COLOURS = ("#d62728", "#1f77b4", "#2ca02c", "#9467bd")


def _ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not math.isfinite(lo) or not math.isfinite(hi) or hi <= lo:
        return [lo]
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 5, 10) if m * mag >= raw), default=raw)
    start = math.ceil(lo / step) * step
    return [start + i * step for i in range(int((hi - start) / step) + 1)]


def scatter_svg(
    series: Sequence[tuple[str, Array, Array]],
    x_label: str,
    y_label: str,
    title: str,
    width: int = 520,
    height: int = 300,
    max_points: int = 1500,
) -> str:
    """An SVG scatter plot of ``(label, x, y)`` series (subsampled to ``max_points``)."""
    left, right, top, bottom = 70, 15, 28, 42
    xs = np.concatenate([np.asarray(s[1], dtype=float) for s in series])
    ys = np.concatenate([np.asarray(s[2], dtype=float) for s in series])
    good = np.isfinite(xs) & np.isfinite(ys)
    xs, ys = xs[good], ys[good]
    x0, x1 = (float(xs.min()), float(xs.max())) if xs.size else (0.0, 1.0)
    y0, y1 = (float(np.quantile(ys, 0.001)), float(np.quantile(ys, 0.999))) if ys.size else (0, 1)
    if x1 <= x0:
        x1 = x0 + 1.0
    if y1 <= y0:
        y0, y1 = y0 - 1.0, y1 + 1.0
    pad = 0.05 * (y1 - y0)
    y0, y1 = y0 - pad, y1 + pad
    pw, ph = width - left - right, height - top - bottom

    def px(x: Array) -> Array:
        return left + (x - x0) / (x1 - x0) * pw

    def py(y: Array) -> Array:
        return top + (1.0 - (np.clip(y, y0, y1) - y0) / (y1 - y0)) * ph

    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">',
        f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="white" stroke="#999"/>',
        f'<text x="{width / 2}" y="16" text-anchor="middle" font-size="12">'
        f"{html.escape(title)}</text>",
    ]
    for t in _ticks(x0, x1):
        xt = float(px(np.array(t)))
        out.append(
            f'<line x1="{xt:.1f}" y1="{top + ph}" x2="{xt:.1f}" y2="{top + ph + 4}" stroke="#333"/>'
        )
        out.append(f'<text x="{xt:.1f}" y="{top + ph + 15}" text-anchor="middle">{t:.3g}</text>')
    for t in _ticks(y0, y1):
        yt = float(py(np.array(t)))
        out.append(
            f'<line x1="{left - 4}" y1="{yt:.1f}" x2="{left + pw}" y2="{yt:.1f}" stroke="#eee"/>'
        )
        out.append(f'<text x="{left - 6}" y="{yt + 4:.1f}" text-anchor="end">{t:.3g}</text>')
    out.append(
        f'<text x="{left + pw / 2}" y="{height - 6}" text-anchor="middle">'
        f"{html.escape(x_label)}</text>"
    )
    out.append(
        f'<text x="14" y="{top + ph / 2}" text-anchor="middle" '
        f'transform="rotate(-90 14 {top + ph / 2})">{html.escape(y_label)}</text>'
    )
    rng = np.random.default_rng(0)
    for i, (label, sx, sy) in enumerate(series):
        x, y = np.asarray(sx, dtype=float), np.asarray(sy, dtype=float)
        if len(x) > max_points:
            pick = np.sort(rng.choice(len(x), max_points, replace=False))
            x, y = x[pick], y[pick]
        colour = _COLOURS[i % len(_COLOURS)]
        dots = "".join(
            f'<circle cx="{a:.1f}" cy="{b:.1f}" r="1.3"/>'
            for a, b in zip(px(x), py(y), strict=True)
        )
        out.append(f'<g fill="{colour}" fill-opacity="0.55">{dots}</g>')
        out.append(
            f'<text x="{left + 8}" y="{top + 14 + 13 * i}" fill="{colour}">'
            f"{html.escape(label)}</text>"
        )
    out.append("</svg>")
    return "\n".join(out)
