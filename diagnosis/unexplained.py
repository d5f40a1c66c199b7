"""Channels that no selected effect explains, and the verdict of a diagnosis.

After the selection, a channel is unexplained when its held-out residual is still not
its noise: chi-square beyond white noise at ``1e-3`` over the channels (Bonferroni)
and an RMS above 1.2 times its noise floor (the scored set's own bound for "within
the noise"). A channel whose stream stands still while the other moves (a frozen
setpoint, a joint that never moved) is not fitted at all and is reported as such.
"""

from __future__ import annotations

from collections.abc import Sized

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from diagnosis.channels import ChannelCheck
from diagnosis.locate import flagged_windows

__all__ = ["EXIT_CODES", "VERDICTS", "unexplained_channels", "verdict"]

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: The verdicts, and the exit code ``hricell diagnose`` gives each (2 is a bad input).
VERDICTS = ("match", "mismatch", "mismatch, partly explained", "mismatch, unexplained")
EXIT_CODES = {
    "match": 0,
    "mismatch": 1,
    "mismatch, partly explained": 3,
    "mismatch, unexplained": 3,
}
#: Held-out RMS over the noise floor above which a residual is not noise.
MAX_RATIO = 1.2


def _rms(x: Array) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else 0.0


def unexplained_channels(
    checks: list[ChannelCheck],
    t_s: Array,
    residual: Array,
    held: Index,
    sigma: Array,
    alpha: float = 1e-3,
) -> list[dict[str, object]]:
    """The channels the final model leaves unexplained.

    Args:
        checks: Each channel's check, in column order.
        t_s: Sample times, s.
        residual: Measured minus the final model's prediction (samples x channels).
        held: The held-out samples.
        sigma: Each channel's noise floor, SI unit.
        alpha: The whole diagnosis's false-alarm level, shared over the channels.

    Returns:
        ``{"channel", "unit", "time_windows", "heldout_rms", "noise_floor_rms",
        "evidence"}`` per unexplained channel.
    """
    out: list[dict[str, object]] = []
    n = max(len(checks), 1)
    whole = [(float(t_s[0]), float(t_s[-1]))]
    for j, c in enumerate(checks):
        r_held = residual[held, j]
        entry: dict[str, object] = {
            "channel": c.name,
            "unit": c.unit.si,
            "heldout_rms": _rms(r_held),
            "noise_floor_rms": float(sigma[j]),
        }
        if not c.comparable:
            if c.agrees:
                continue
            out.append(entry | {"time_windows": whole, "evidence": c.describe()})
            continue
        z = r_held / sigma[j]
        chi2 = float(np.sum(z * z))
        ratio = _rms(r_held) / float(sigma[j])
        if len(z) == 0 or stats.chi2.sf(chi2, len(z)) >= alpha / n or ratio <= MAX_RATIO:
            continue
        zj = (residual[:, j] / sigma[j])[:, None]
        out.append(
            entry
            | {
                "time_windows": flagged_windows(t_s, zj) or whole,
                "evidence": f"held-out RMS {ratio:.3g}x its noise floor after the selected "
                f"effects (chi^2/dof {chi2 / len(z):.3g}): no candidate explains it",
            }
        )
    return out


def verdict(findings: Sized, ambiguous: Sized, unexplained: Sized) -> str:
    """``match`` only when nothing was found and every channel is its noise;
    ``mismatch`` when the findings explain every channel."""
    named = len(findings) > 0 or len(ambiguous) > 0
    if len(unexplained) > 0:
        return "mismatch, partly explained" if named else "mismatch, unexplained"
    return "mismatch" if named else "match"
