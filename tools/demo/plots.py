"""The demo report's pictures: the separation / override plot, the latency bars, the
per-service cost table and the README's picture."""

from __future__ import annotations

import html
import io
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tools.demo.cost import COST_COLUMNS, cost_rows, cost_total_row

if TYPE_CHECKING:
    from tools.demo.report import DemoFigures

__all__ = ["cost_table", "latency_png", "picture_png", "plot_png"]


def plot_png(fig: DemoFigures) -> bytes:
    """Separation and S_p, the speed override, and the skeletons' error against time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(fig.t_s)
    f, (a, b, c) = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    a.plot(t, fig.separation, label="separation (m)", lw=1.2)
    a.plot(t, fig.sp, label="S_p at the allowed speed (m)", lw=1.2)
    a.set_ylabel("m")
    a.legend(loc="upper right", fontsize=8)
    a.grid(alpha=0.3)
    b.plot(t, fig.scale, color="tab:green", lw=1.2)
    b.set_ylabel("speed override")
    b.set_ylim(-0.05, 1.05)
    b.grid(alpha=0.3)
    for te, label in fig.events:
        if label.startswith("virtual part") and ("placed" in label or "created" in label):
            b.axvline(te, color="tab:purple", lw=0.8, ls="--")
    if fig.tracking_error_m:
        times, errs = zip(*fig.tracking_error_m, strict=True)
        c.plot(
            times, np.asarray(errs) * 100, ".", ms=2, color="tab:red", label="skeleton MPJPE (cm)"
        )
        c.legend(loc="upper right", fontsize=8)
    c.set_ylabel("cm")
    c.grid(alpha=0.3)
    c.set_xlabel("time (s)")
    f.tight_layout()
    buf = io.BytesIO()
    f.savefig(buf, format="png", dpi=90)
    plt.close(f)
    return buf.getvalue()


def latency_png(fig: DemoFigures) -> bytes:
    """Latency per stream: p50, p95 and p99 as bars, the maximum as a cross (ms)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted(k for k, v in fig.latency_ms.items() if v)
    f, ax = plt.subplots(figsize=(9, 0.6 + 0.6 * max(len(names), 1)))
    y = np.arange(len(names))
    for q, dy, colour in ((99, 0.25, "tab:red"), (95, 0.0, "tab:orange"), (50, -0.25, "tab:blue")):
        values = [float(np.percentile(fig.latency_ms[n], q)) for n in names]
        ax.barh(y + dy, values, height=0.25, color=colour, label=f"p{q}")
    top = [float(np.max(fig.latency_ms[n])) for n in names]
    ax.plot(top, y + 0.25, "kx", ms=6, label="max")
    ax.set_yticks(y, names, fontsize=8)
    ax.set_xlabel("ms")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3, axis="x")
    f.tight_layout()
    buf = io.BytesIO()
    f.savefig(buf, format="png", dpi=90)
    plt.close(f)
    return buf.getvalue()


def cost_table(fig: DemoFigures) -> str:
    """``services_cost`` as an HTML table."""
    cost = fig.report.get("services_cost", {})
    rows = cost_rows(cost)
    if not rows:
        return "<p>(no heartbeats recorded)</p>"
    rows.append(cost_total_row(cost))
    head = "".join(f"<th>{html.escape(c)}</th>" for c in COST_COLUMNS)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def picture_png(fig: DemoFigures, plot_png: bytes, path: Path) -> None:
    """One picture for the README: the overlay at the moment a part was placed (or the
    last overlay) above the separation / override plot."""
    import cv2

    chosen = next((d for _, label, d in fig.snapshots if label == "placed"), None)
    chosen = chosen or fig.report.get("last_overlay")
    plot = cv2.imdecode(np.frombuffer(plot_png, np.uint8), cv2.IMREAD_COLOR)
    if chosen is None:
        cv2.imwrite(str(path), plot)
        return
    snap = cv2.imdecode(np.frombuffer(chosen, np.uint8), cv2.IMREAD_COLOR)
    w = plot.shape[1]
    snap = cv2.resize(snap, (w, int(snap.shape[0] * w / snap.shape[1])))
    cv2.imwrite(str(path), np.vstack([snap, plot]))
