"""Scoring the diagnosis on recordings with concealed effects (``hricell diagnose-bench``)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from diagnosis.diagnose import diagnose_arrays
from diagnosis.generate import Case, effects_of, gravity_function, make_moves, simulate
from kinematics import ArmModel

__all__ = ["DEV_SEED", "SCORED_SEED", "CaseResult", "Score", "run_cases"]

DEV_SEED = 1  #: the cases used while developing
SCORED_SEED = 7  #: the scored set (never looked at while tuning)


@dataclass
class CaseResult:
    """What the diagnosis said about one case."""

    case: Case
    found: list[str]
    ambiguous: list[list[str]]
    param_errors: dict[str, float]
    heldout_over_noise: float
    seconds: float
    minutes: float
    parameters: dict[str, object] = field(default_factory=dict)
    cpu_seconds: float = 0.0
    unexplained: list[str] = field(default_factory=list)

    @property
    def kind(self) -> str:
        """``null``, ``single`` or ``pair``."""
        return {0: "null", 1: "single"}.get(len(self.case.truth), "pair")

    @property
    def stream(self) -> bool:
        """A case of what logs do to the streams (quantised, frozen), scored apart too
        (the camera cases have none)."""
        return getattr(self.case, "quantum_rad", 0.0) > 0 or bool(self.expected_unexplained)

    @property
    def expected_unexplained(self) -> list[str]:
        """The channels the case should leave unexplained (none for a camera case)."""
        return list(getattr(self.case, "unexplained", []))

    @property
    def correct(self) -> bool:
        """Exactly the hidden effects named (none for a null case), nothing ambiguous,
        and exactly the case's frozen channel (if any) listed as unexplained."""
        return (
            set(self.found) == set(self.case.truth)
            and not self.ambiguous
            and set(self.unexplained) == set(self.expected_unexplained)
        )


def _param_error(truth: object, fitted: object) -> float:
    """|fitted - true| / |true|: vector norms when either is per joint (a value tied
    over the joints stands for every joint)."""
    if isinstance(truth, list) or isinstance(fitted, dict):
        f = np.asarray(list(fitted.values()) if isinstance(fitted, dict) else fitted, dtype=float)
        t = np.asarray(truth, dtype=float)
        size = max(np.size(f), np.size(t))
        t, f = np.broadcast_to(t, (size,)), np.broadcast_to(f, (size,))
        return float(np.linalg.norm(f - t)) / max(float(np.linalg.norm(t)), 1e-12)
    return float(abs(float(fitted) - float(truth)) / max(abs(float(truth)), 1e-12))  # type: ignore[arg-type]


def run_case(arm: ArmModel, case: Case) -> CaseResult:
    """Generate one case's recording and diagnose it."""
    rng = np.random.default_rng(case.seed)
    moves = make_moves(arm, rng, case.duration_s)
    eff, timing = effects_of(case, arm.dof)
    rec = simulate(
        arm,
        moves,
        eff,
        timing,
        case.duration_s,
        rng,
        window_s=case.window_s,
        quantum_rad=case.quantum_rad,
        frozen_joint=case.frozen_joint,
    )
    t0, c0 = time.perf_counter(), time.process_time()
    diag = diagnose_arrays(
        rec.t_exp,
        rec.q_exp,
        rec.t_meas,
        rec.q_meas,
        rec.names,
        gravity_function(arm),  # type: ignore[arg-type]
    )
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    r = diag.report
    findings = r["findings"]
    assert isinstance(findings, list)
    found = [f["effect"] for f in findings]
    params = {f["effect"]: next(iter(f["parameters"].values())) for f in findings}
    errors = {k: _param_error(v, params[k]) for k, v in case.truth.items() if k in params}
    # Held-out RMS over the noise floor on the channels that can be explained.
    held, noise = r["heldout_rms_per_channel"], r["noise_floor_per_channel"]
    assert isinstance(held, dict) and isinstance(noise, dict)
    kept = [c for c in rec.names if c not in case.unexplained]
    ratio = math.sqrt(sum(held[c] ** 2 for c in kept) / sum(noise[c] ** 2 for c in kept))
    unexplained = r["unexplained"]
    assert isinstance(unexplained, list)
    return CaseResult(
        case,
        found,
        [a["effects"] for a in r["ambiguous"]],  # type: ignore[attr-defined]
        errors,
        ratio,
        seconds,
        float(rec.t_meas[-1] - rec.t_meas[0]) / 60.0,
        params,
        cpu,
        [u["channel"] for u in unexplained],
    )


@dataclass
class Score:
    """The bench's table figures."""

    results: list[CaseResult]

    def rate(self, kind: str) -> float:
        """Fraction of ``kind`` cases named exactly right (``stream``: the quantised
        and frozen-stream cases, which also count under their own kind)."""
        rs = [r for r in self.results if (r.stream if kind == "stream" else r.kind == kind)]
        return sum(r.correct for r in rs) / len(rs) if rs else float("nan")

    @property
    def param_errors(self) -> list[float]:
        """Relative parameter errors of the hidden effects that were named."""
        return [e for r in self.results for e in r.param_errors.values()]

    @property
    def param_error_median(self) -> float:
        """Median relative parameter error."""
        e = self.param_errors
        return float(np.median(e)) if e else float("nan")

    @property
    def s_per_min(self) -> float:
        """Diagnosis seconds per minute of recording."""
        return sum(r.seconds for r in self.results) / sum(r.minutes for r in self.results)

    @property
    def cpu_s_per_min(self) -> float:
        """Process CPU seconds per minute of recording (what a loaded machine hides)."""
        return sum(r.cpu_seconds for r in self.results) / sum(r.minutes for r in self.results)

    def heldout_ratio(self) -> tuple[float, float]:
        """(median held-out RMS / noise floor, fraction within 1.2x) over non-null cases."""
        v = [r.heldout_over_noise for r in self.results if r.kind != "null"]
        if not v:
            return float("nan"), float("nan")
        return float(np.median(v)), float(np.mean(np.asarray(v) <= 1.2))

    def table(self) -> str:
        """The per-case lines and the summary table."""
        lines = [f"{'case':30s} {'truth':28s} {'found':28s} {'param err':>9s} {'ho/noise':>8s} ok"]
        for r in self.results:
            truth = "+".join(r.case.truth) or "-"
            found = "+".join(r.found) or "-"
            if r.ambiguous:
                found += " amb:" + "|".join("/".join(a) for a in r.ambiguous)
            if r.unexplained:
                found += " unexpl:" + ",".join(r.unexplained)
            err = max(r.param_errors.values()) if r.param_errors else float("nan")
            lines.append(
                f"{r.case.name:30s} {truth:28s} {found:28s} {err:9.3g} "
                f"{r.heldout_over_noise:8.3f} {'yes' if r.correct else 'NO'}"
            )
        med, within = self.heldout_ratio()
        within15 = float(np.mean(np.asarray(self.param_errors) <= 0.15)) if self.param_errors else 0
        lines += [
            "",
            f"single-effect identification  {self.rate('single'):.3f}  (goal >= 0.90)",
            f"two-effect identification     {self.rate('pair'):.3f}  (goal >= 0.75)",
            f"null clean rate               {self.rate('null'):.3f}  (goal >= 0.95)",
            f"parameter error median        {self.param_error_median:.4f}  "
            f"({within15:.3f} within 15 %)",
            f"held-out RMS / noise floor    median {med:.3f}, {within:.3f} within 1.2x",
            f"seconds per minute            {self.s_per_min:.2f}  (goal <= 5; CPU "
            f"{self.cpu_s_per_min:.2f})",
        ]
        if any(r.stream for r in self.results):
            lines.insert(
                -3,
                f"quantised / frozen streams    {self.rate('stream'):.3f}  (their effects "
                "named, the frozen channel alone unexplained)",
            )
        return "\n".join(lines)


def run_cases(arm: ArmModel, cases: list[Case], progress: object = None) -> Score:
    """Run every case (``progress(result)`` after each)."""
    results = []
    for c in cases:
        r = run_case(arm, c)
        results.append(r)
        if callable(progress):
            progress(r)
    return Score(results)
