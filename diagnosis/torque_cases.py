"""Concealed torque terms for the benchmark: a simulated Panda ([GAZ-PANDA]'s identified
inertias) following a Fourier-series exciting trajectory, as in the paper's own
identification runs, its measured torques the rigid-body model's plus hidden
friction, sensor offset and gain on chosen joints, plus noise.

The trajectory is smooth by construction (sums of sinusoids, analytic velocities and
accelerations), so the rigid-body torque of the truth is exact; the diagnosis sees
only the measured positions (1 kHz, 1e-6 rad noise) and torques (0.02 N m noise) and
differentiates the positions itself. A case is correct when exactly the hidden
(joint, term) pairs are found.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from configs import CONFIGS_DIR
from diagnosis.diagnose import diagnose_tables
from diagnosis.table import JointTable
from kinematics import ArmModel, load_robot_config

__all__ = [
    "TorqueCase",
    "TorqueResult",
    "TorqueScore",
    "payload_torques",
    "run_torque_cases",
    "torque_cases",
]

Array = NDArray[np.float64]

ROBOT = CONFIGS_DIR / "robots" / "franka_panda.toml"
RATE_HZ = 1000.0
DURATION_S = 20.0
POSITION_NOISE_RAD = 1e-6
TORQUE_NOISE_NM = 0.02
#: Payload mass bands, kg (the centre of mass 30-120 mm out along the flange's z).
PAYLOAD_KG = {"low": (0.2, 0.5), "high": (1.0, 3.0)}
#: Torque stream latency bands, s.
LATENCY_S = {"low": (0.003, 0.008), "high": (0.015, 0.04)}
#: Magnitude bands per term (low: a few times what the noise hides over a run).
BANDS = {
    "torque_scale": {"low": (0.01, 0.02), "high": (0.04, 0.10)},
    "torque_offset": {"low": (0.03, 0.08), "high": (0.2, 0.5)},
    "coulomb_friction": {"low": (0.05, 0.12), "high": (0.3, 0.6)},
    "viscous_friction": {"low": (0.03, 0.08), "high": (0.2, 0.5)},
}


@dataclass
class TorqueCase:
    """One recording's recipe: hidden terms as ``{joint index: {term: value}}``, and a
    payload ``(mass kg, centre of mass in the flange frame m)`` or None."""

    name: str
    seed: int
    truth: dict[int, dict[str, float]] = field(default_factory=dict)
    payload: tuple[float, tuple[float, float, float]] | None = None
    latency_s: float = 0.0

    @property
    def pairs(self) -> set[tuple[str, str]]:
        """The hidden (channel, term) pairs; a payload is ``("payload", "payload")``, a
        latency ``("latency", "latency")``."""
        out = {(f"tau{j + 1}_nm", t) for j, terms in self.truth.items() for t in terms}
        out |= {("payload", "payload")} if self.payload else set()
        return out | ({("latency", "latency")} if self.latency_s else set())


def payload_torques(
    arm: ArmModel, q: Array, qd: Array, qdd: Array, mass_kg: float, com_flange_m: Array
) -> Array:
    """The joint torques a point mass at ``com_flange_m`` (flange frame) adds to
    ``arm``'s motion: the inverse dynamics of the arm with the mass appended to its
    last link minus the arm's own (not the regressor the diagnosis fits with)."""
    loaded = arm.model.copy()
    flange = loaded.frames[arm.frame_ids["flange"]]
    c = flange.placement.act(np.asarray(com_flange_m, dtype=float))
    loaded.appendBodyToJoint(
        flange.parentJoint, pin.Inertia(mass_kg, c, np.zeros((3, 3))), pin.SE3.Identity()
    )
    a, b = loaded.createData(), arm.model.createData()
    return np.array(
        [
            pin.rnea(loaded, a, q[k], qd[k], qdd[k]) - pin.rnea(arm.model, b, q[k], qd[k], qdd[k])
            for k in range(len(q))
        ]
    )


def _payload(band: str, rng: np.random.Generator) -> tuple[float, tuple[float, float, float]]:
    lo, hi = PAYLOAD_KG[band]
    mass = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    com = (
        float(rng.uniform(-0.03, 0.03)),
        float(rng.uniform(-0.03, 0.03)),
        float(rng.uniform(0.03, 0.12)),
    )
    return mass, com


@dataclass
class TorqueResult:
    """What the diagnosis found in one case."""

    case: TorqueCase
    found: set[tuple[str, str]]
    param_errors: list[float]
    seconds: float

    @property
    def correct(self) -> bool:
        """Exactly the hidden (channel, term) pairs found."""
        return self.found == self.case.pairs


def _draw(term: str, band: str, rng: np.random.Generator) -> float:
    lo, hi = BANDS[term][band]
    v = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    return 1.0 + v * float(rng.choice([-1.0, 1.0])) if term == "torque_scale" else v


def torque_cases(seed0: int, quick: bool = False) -> list[TorqueCase]:
    """Each term alone on one joint at two magnitudes, pairs on two joints, nulls."""
    rng = np.random.default_rng(seed0 + 900)
    seed = seed0 * 1000 + 900
    cases: list[TorqueCase] = []
    for term in BANDS:
        for band in ("low", "high"):
            seed += 1
            j = int(rng.integers(0, 7))
            cases.append(TorqueCase(f"{term}/{band}", seed, {j: {term: _draw(term, band, rng)}}))
    for _ in range(2 if quick else 4):
        seed += 1
        a, b = (int(x) for x in rng.choice(7, size=2, replace=False))
        cases.append(
            TorqueCase(
                "friction+offset",
                seed,
                {
                    a: {
                        "coulomb_friction": _draw("coulomb_friction", "high", rng),
                        "viscous_friction": _draw("viscous_friction", "high", rng),
                    },
                    b: {"torque_offset": _draw("torque_offset", "high", rng)},
                },
            )
        )
    for band in ("low", "high"):
        seed += 1
        cases.append(TorqueCase(f"payload/{band}", seed, payload=_payload(band, rng)))
    for band in ("low", "high"):
        seed += 1
        lo, hi = LATENCY_S[band]
        cases.append(TorqueCase(f"latency/{band}", seed, latency_s=float(rng.uniform(lo, hi))))
    for _ in range(1 if quick else 2):
        seed += 1
        j = int(rng.integers(0, 7))
        friction = {j: {"coulomb_friction": _draw("coulomb_friction", "high", rng)}}
        cases.append(TorqueCase("payload+friction", seed, friction, _payload("high", rng)))
    for i in range(2 if quick else 4):
        seed += 1
        cases.append(TorqueCase(f"null/{i}", seed))
    return cases


def _motion(arm: ArmModel, rng: np.random.Generator) -> tuple[Array, Array, Array, Array]:
    """A five-harmonic Fourier trajectory per joint inside 60 % of its range."""
    t = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    mid, half = 0.5 * (arm.lower() + arm.upper()), 0.3 * (arm.upper() - arm.lower())
    w = 2 * np.pi * 0.1 * np.arange(1, 6)  # 0.1 Hz fundamental, as [GAZ-PANDA]'s
    q, qd, qdd = (np.zeros((len(t), arm.dof)) for _ in range(3))
    for j in range(arm.dof):
        amp = rng.uniform(-1, 1, 5) / np.arange(1, 6) * 0.45 * min(half[j], 1.2)
        phase = rng.uniform(0, 2 * np.pi, 5)
        arg = np.outer(t, w) + phase
        q[:, j] = mid[j] + np.sin(arg) @ amp
        qd[:, j] = np.cos(arg) @ (amp * w)
        qdd[:, j] = -np.sin(arg) @ (amp * w * w)
    return t, q, qd, qdd


def run_torque_case(arm: ArmModel, case: TorqueCase) -> TorqueResult:
    """Simulate one case and diagnose its torques."""
    rng = np.random.default_rng(case.seed)
    t, q, qd, qdd = _motion(arm, rng)
    tau = np.array([arm.inverse_dynamics(q[k], qd[k], qdd[k]) for k in range(len(t))])
    for j, terms in case.truth.items():
        tau_j = tau[:, j].copy()
        for term, v in terms.items():
            if term == "torque_scale":
                tau[:, j] += (v - 1.0) * tau_j
            elif term == "torque_offset":
                tau[:, j] += v
            elif term == "coulomb_friction":
                tau[:, j] += v * np.tanh(qd[:, j] / 0.01)
            else:
                tau[:, j] += v * qd[:, j]
    if case.payload is not None:
        tau += payload_torques(arm, q, qd, qdd, case.payload[0], np.array(case.payload[1]))
    if case.latency_s:
        tau = np.column_stack([np.interp(t - case.latency_s, t, tau[:, j]) for j in range(arm.dof)])
    q_meas = q + rng.normal(0.0, POSITION_NOISE_RAD, q.shape)
    tau_meas = tau + rng.normal(0.0, TORQUE_NOISE_NM, tau.shape)
    qn = [f"q{i + 1}_rad" for i in range(arm.dof)]
    tn = [f"tau{i + 1}_nm" for i in range(arm.dof)]
    expected = JointTable(t, qn, q)
    measured = JointTable(t, qn + tn, np.hstack([q_meas, tau_meas]))
    t0 = time.perf_counter()
    diag = diagnose_tables(expected, measured, arm=arm)
    seconds = time.perf_counter() - t0
    fits = diag.report["torques"]["channels"]  # type: ignore[index]
    found = {(f["channel"], term) for f in fits for term in f["terms"]}
    payload = diag.report["torques"].get("payload")  # type: ignore[attr-defined]
    if payload is not None:
        found.add(("payload", "payload"))
    latency = diag.report["torques"].get("latency_s")  # type: ignore[attr-defined]
    if latency is not None:
        found.add(("latency", "latency"))
    errors = []
    for j, terms in case.truth.items():
        fit = next(f for f in fits if f["channel"] == f"tau{j + 1}_nm")
        for term, v in terms.items():
            if term in fit["terms"]:
                got = float(fit["terms"][term]["value"])
                size = abs(v - 1.0) if term == "torque_scale" else abs(v)
                errors.append(abs(got - v) / size)
    if case.payload is not None and payload is not None:
        errors.append(abs(payload["mass_kg"]["value"] - case.payload[0]) / case.payload[0])
    if case.latency_s and latency is not None:
        errors.append(abs(latency["value"] - case.latency_s) / case.latency_s)
    return TorqueResult(case, found, errors, seconds)


@dataclass
class TorqueScore:
    """The torque cases' figures."""

    results: list[TorqueResult]

    def rate(self, kind: str) -> float:
        """Correct share of ``single``, ``pair`` or ``null`` cases."""

        def kind_of(r: TorqueResult) -> str:
            n = len(r.case.pairs)
            return "null" if n == 0 else "single" if n == 1 else "pair"

        rs = [r for r in self.results if kind_of(r) == kind]
        return sum(r.correct for r in rs) / len(rs) if rs else float("nan")

    @property
    def param_error_median(self) -> float:
        """Median relative error of the hidden terms found (the scale's over |s - 1|)."""
        e = [x for r in self.results for x in r.param_errors]
        return float(np.median(e)) if e else float("nan")

    @property
    def s_per_min(self) -> float:
        """Seconds of torque diagnosis (positions included) per minute of recording."""
        return sum(r.seconds for r in self.results) / (len(self.results) * DURATION_S / 60.0)

    def table(self) -> str:
        """One line per case and the summary."""
        lines = [f"{'case':22s} {'hidden':44s} {'found':44s} ok"]
        for r in self.results:
            hidden = ",".join(sorted(f"{c}:{t}" for c, t in r.case.pairs)) or "-"
            found = ",".join(sorted(f"{c}:{t}" for c, t in r.found)) or "-"
            lines.append(
                f"{r.case.name:22s} {hidden:44s} {found:44s} {'yes' if r.correct else 'NO'}"
            )
        lines += [
            "",
            f"torque single-term identification {self.rate('single'):.3f}",
            f"torque two-joint identification   {self.rate('pair'):.3f}",
            f"torque null clean rate            {self.rate('null'):.3f}",
            f"torque parameter error median     {self.param_error_median:.4f}",
            f"seconds per minute                {self.s_per_min:.2f}",
        ]
        return "\n".join(lines)


def run_torque_cases(cases: list[TorqueCase]) -> TorqueScore:
    """Every case on the Panda."""
    arm = ArmModel.from_config(load_robot_config(ROBOT))
    return TorqueScore([run_torque_case(arm, c) for c in cases])
