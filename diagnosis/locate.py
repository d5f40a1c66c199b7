"""Locate a mismatch: the noise floor, normalised residuals, which channels, which
time windows (change points), which region (velocity sign, joint configuration),
and a whiteness / chi-square test against the noise model.

The noise floor of each channel is estimated from the data alone: the second
difference of consecutive residual samples, ``r[k+1] - 2 r[k] + r[k-1]``, removes
anything smooth (every modelled effect is smooth at the sampling rate, or changes
only at a few instants) and leaves white noise with variance ``6 sigma^2``; its
median absolute deviation gives ``sigma = 1.4826 MAD / sqrt(6)``, robust to the
few samples where an effect has a kink (a reversal, a change of acceleration).

On a channel quantised coarsely against its noise (the rounding noise over a fifth of
the MAD's sigma) the second differences take a few discrete values (multiples of
the step), so their median absolute deviation jumps between 0 and the step; there the
standard deviation of the central 99 % of them is used instead (scaled to be a
Gaussian's), which is ``sqrt(noise^2 + step^2 / 12)`` for noise and rounding together.
A finely quantised channel (a log's last decimal far below its noise) keeps the MAD,
which the residual's kinks do not inflate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import stats

__all__ = [
    "ChannelStats",
    "Segment",
    "channel_stats",
    "elevated_segment",
    "flagged_windows",
    "noise_floor",
    "regions",
    "residual_correlation",
]

Array = NDArray[np.float64]


#: The central share of second differences a quantised channel's sigma is taken from,
#: and the factor that makes a Gaussian's standard deviation of it (1 / 0.9616).
_CENTRAL = 0.99
_CENTRAL_GAUSS = 1.0399


#: Rounding noise over the MAD's sigma above which a channel counts as coarsely quantised.
_COARSE = 0.2


def residual_correlation(r: Array, lag: int = 1) -> float:
    """The correlation of a residual with itself ``lag`` samples later, clipped to
    ``[0, 0.99]``: the factor ``(1 + rho) / (1 - rho)`` by which correlated residuals
    widen a least-squares interval. 0 for too short or constant residuals."""
    if len(r) <= 2 * lag:
        return 0.0
    a, b = r[:-lag], r[lag:]
    if float(np.std(a)) == 0.0 or float(np.std(b)) == 0.0:
        return 0.0
    rho = float(np.corrcoef(a, b)[0, 1])
    return min(max(rho, 0.0), 0.99) if math.isfinite(rho) else 0.0


def noise_floor(residual: Array, rounding_sigma: Array | None = None) -> Array:
    """Per-channel white-noise sigma of ``residual`` (samples x channels); a channel
    whose rounding noise ``rounding_sigma`` (0: continuous) is coarse against it by the
    trimmed standard deviation (module doc)."""
    d2 = residual[2:] - 2.0 * residual[1:-1] + residual[:-2]
    med = np.median(d2, axis=0)
    mad = np.median(np.abs(d2 - med), axis=0)
    sigma = 1.4826 * mad / np.sqrt(6.0)
    fallback = np.std(d2, axis=0) / np.sqrt(6.0)  # MAD can be 0
    sigma = np.where(sigma > 0, sigma, fallback)
    coarse = (
        np.zeros(residual.shape[1], dtype=bool)
        if rounding_sigma is None
        else (rounding_sigma > 0) & (rounding_sigma > _COARSE * 1.4826 * mad / np.sqrt(6.0))
    )
    for j in np.flatnonzero(coarse):
        dev = np.abs(d2[:, j] - med[j])
        central = d2[dev <= np.quantile(dev, _CENTRAL), j]
        sigma[j] = _CENTRAL_GAUSS * float(np.std(central)) / np.sqrt(6.0)
    out: Array = np.maximum(sigma, 1e-12)
    return out


@dataclass(frozen=True)
class ChannelStats:
    """Residual of one channel against its noise floor."""

    name: str
    noise_sigma: float
    rms: float
    chi2_per_dof: float
    p_value: float
    lag1_autocorr: float
    ljung_box_p: float

    @property
    def consistent(self) -> bool:
        """Chi-square and whiteness both pass at the 1e-3 level."""
        return self.p_value > 1e-3 and self.ljung_box_p > 1e-3


def channel_stats(
    names: list[str], r: Array, sigma: Array, max_lag: int = 10
) -> list[ChannelStats]:
    """Chi-square of ``r / sigma`` per channel and the Ljung-Box whiteness test."""
    out: list[ChannelStats] = []
    n = r.shape[0]
    for j, name in enumerate(names):
        z = r[:, j] / sigma[j]
        chi2 = float(np.sum(z * z))
        p = float(stats.chi2.sf(chi2, n))
        zc = z - z.mean()
        den = float(np.sum(zc * zc)) or 1.0
        ac = np.array([float(np.sum(zc[k:] * zc[:-k])) / den for k in range(1, max_lag + 1)])
        q = n * (n + 2) * float(np.sum(ac * ac / (n - np.arange(1, max_lag + 1))))
        out.append(
            ChannelStats(
                name,
                float(sigma[j]),
                float(np.sqrt(np.mean(r[:, j] ** 2))),
                chi2 / n,
                p,
                float(ac[0]),
                float(stats.chi2.sf(q, max_lag)),
            )
        )
    return out


def _blocks(t: Array, block_s: float) -> NDArray[np.int64]:
    out: NDArray[np.int64] = np.floor((t - t[0]) / block_s).astype(np.int64)
    return out


def flagged_windows(
    t: Array, z: Array, block_s: float = 1.0, alpha: float = 1e-3
) -> list[tuple[float, float]]:
    """Time windows whose summed ``z^2`` is not noise (chi-square, Bonferroni over
    blocks), merged when adjacent."""
    b = _blocks(t, block_s)
    nb = int(b.max()) + 1
    s = np.bincount(b, weights=np.sum(z * z, axis=1), minlength=nb)
    n = np.bincount(b, minlength=nb) * z.shape[1]
    bad = np.array([n[i] > 0 and stats.chi2.sf(s[i], n[i]) < alpha / nb for i in range(nb)])
    out: list[tuple[float, float]] = []
    for i in np.flatnonzero(bad):
        a, e = float(t[0] + i * block_s), float(min(t[-1], t[0] + (i + 1) * block_s))
        if out and abs(out[-1][1] - a) < 1e-9:
            out[-1] = (out[-1][0], e)
        else:
            out.append((a, e))
    return out


@dataclass(frozen=True)
class Segment:
    """The single time segment where the residual level differs most from the rest."""

    start_s: float
    end_s: float
    inside: float  # mean z^2 inside
    outside: float  # mean z^2 outside
    gain: float  # log-likelihood ratio of the two-level model over one level


def elevated_segment(t: Array, z: Array, block_s: float = 0.5) -> Segment | None:
    """Two change points by exhaustive search over blocks: the segment whose mean
    ``z^2`` (a scaled chi-square) differs most, by likelihood ratio, from outside it."""
    b = _blocks(t, block_s)
    nb = int(b.max()) + 1
    if nb < 4:
        return None
    s = np.bincount(b, weights=np.sum(z * z, axis=1), minlength=nb)
    n = np.bincount(b, minlength=nb).astype(float) * z.shape[1]
    cs, cn = np.concatenate([[0], np.cumsum(s)]), np.concatenate([[0], np.cumsum(n)])
    total_s, total_n = cs[-1], cn[-1]

    def ll(ss: Array, nn: Array) -> Array:
        v = np.maximum(ss / np.maximum(nn, 1), 1e-12)
        return -0.5 * nn * np.log(v)

    base = float(ll(np.array([total_s]), np.array([total_n]))[0])
    i, j = np.triu_indices(nb + 1, k=2)
    si, ni = cs[j] - cs[i], cn[j] - cn[i]
    so, no = total_s - si, total_n - ni
    ok = (ni > 0) & (no > 0)
    gain = np.where(ok, ll(si, ni) + ll(so, no) - base, -np.inf)
    k = int(np.argmax(gain))
    if not np.isfinite(gain[k]):
        return None
    a, e = int(i[k]), int(j[k])
    return Segment(
        float(t[0] + a * block_s),
        float(min(t[-1], t[0] + e * block_s)),
        float(si[k] / ni[k]),
        float(so[k] / no[k]),
        float(gain[k]),
    )


def regions(names: list[str], z: Array, velocity: Array, position: Array) -> dict[str, object]:
    """Where the residual is largest: RMS of ``z`` per channel by sign of the joint's
    expected velocity (moving +, moving -, still) and by tercile of its position."""
    out: dict[str, object] = {}
    for j, name in enumerate(names):
        v, q, zj = velocity[:, j], position[:, j], z[:, j]
        still = np.abs(v) < 0.02 * max(float(np.max(np.abs(v))), 1e-12)
        sign = {
            "moving_positive": (v > 0) & ~still,
            "moving_negative": (v < 0) & ~still,
            "still": still,
        }
        cuts = np.quantile(q, [1 / 3, 2 / 3])
        terc = {
            f"q_below_{cuts[0]:.3f}": q < cuts[0],
            f"q_{cuts[0]:.3f}_to_{cuts[1]:.3f}": (q >= cuts[0]) & (q < cuts[1]),
            f"q_above_{cuts[1]:.3f}": q >= cuts[1],
        }
        out[name] = {
            "velocity_sign": {
                k: {"rms_sigma": _rms(zj[m]), "mean_sigma": _mean(zj[m]), "n": int(m.sum())}
                for k, m in sign.items()
            },
            "configuration": {
                k: {"rms_sigma": _rms(zj[m]), "n": int(m.sum())} for k, m in terc.items()
            },
        }
    return out


def _rms(x: Array) -> float:
    return float(np.sqrt(np.mean(x * x))) if len(x) else 0.0


def _mean(x: Array) -> float:
    return float(np.mean(x)) if len(x) else 0.0
