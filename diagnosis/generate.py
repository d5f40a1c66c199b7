"""Recordings with concealed effects for ``hricell diagnose-bench``: the simulated
controller (sim/controller.py) runs random point-to-point joint moves; the expected
table is its commanded trajectory, the measured table what link-side encoders
would report with the hidden effects on (servo lag, backlash and gravity sag from
``RobotEffects``; latency, clock drift and the encoder zero error on the stream)
plus white noise, sampled at other instants than the expected one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from configs import CONFIGS_DIR
from kinematics import ArmModel, load_robot_config
from sim.controller import ControllerSettings, Move, RobotController, RobotEffects

__all__ = [
    "BANDS",
    "DEFAULT_ROBOT",
    "Case",
    "Recording",
    "StreamTiming",
    "bench_cases",
    "gravity_function",
    "make_moves",
    "simulate",
]

Array = NDArray[np.float64]

DEFAULT_ROBOT = CONFIGS_DIR / "robots" / "lrmate200ib_table1_dh.toml"
STEP_S = 0.002  # controller step
NOISE_RAD = 1e-4

#: Magnitude bands per effect (low = barely above the 1e-4 rad noise, high = large).
BANDS: dict[str, dict[str, tuple[float, float]]] = {
    "latency": {"low": (3e-4, 1e-3), "mid": (2e-3, 1e-2), "high": (2e-2, 6e-2)},
    "clock_drift": {"low": (50.0, 150.0), "mid": (300.0, 1000.0), "high": (2000.0, 5000.0)},
    "servo_lag": {"low": (3e-4, 1e-3), "mid": (3e-3, 1.5e-2), "high": (3e-2, 8e-2)},
    "backlash": {"low": (4e-4, 1e-3), "mid": (2e-3, 5e-3), "high": (1e-2, 2e-2)},
    "gravity_sag": {"low": (3e-5, 8e-5), "mid": (1e-4, 5e-4), "high": (1e-3, 3e-3)},
    "joint_offset": {"low": (3e-4, 8e-4), "mid": (1e-3, 5e-3), "high": (1e-2, 3e-2)},
}


@dataclass(frozen=True)
class StreamTiming:
    """What happens to the measured stream after the mechanics (not simulator effects)."""

    latency_s: float = 0.0
    clock_drift_ppm: float = 0.0


@dataclass
class Case:
    """One bench recording's recipe: hidden effects (name -> parameter) and window, and
    what the logs do to the streams.

    Attributes:
        name: The case's label.
        seed: Its random seed.
        truth: Hidden effect -> its parameter.
        window_s: The effects are present only here (None: the whole run).
        duration_s: Length of the recording, s.
        quantum_rad: The measured stream's encoder step (0: continuous).
        frozen_joint: A joint (0-based) whose expected stream is frozen at its first
            value while the arm moves (a setpoint the log stopped updating): the
            diagnosis must report it unexplained and fit nothing to it.
    """

    name: str
    seed: int
    truth: dict[str, object] = field(default_factory=dict)
    window_s: tuple[float, float] | None = None
    duration_s: float = 30.0
    quantum_rad: float = 0.0
    frozen_joint: int | None = None

    @property
    def unexplained(self) -> list[str]:
        """The channels the diagnosis should list as unexplained."""
        return [] if self.frozen_joint is None else [f"q{self.frozen_joint + 1}_rad"]


@dataclass
class Recording:
    """Expected and measured joint tables."""

    t_exp: Array
    q_exp: Array
    t_meas: Array
    q_meas: Array
    names: list[str]


def gravity_function(arm: ArmModel) -> object:
    """q -> gravity torque, as the simulator computes it (sim/engine.py)."""
    model, data = arm.model, arm.model.createData()
    return lambda q: pin.computeGeneralizedGravity(model, data, np.asarray(q, dtype=float))


def make_moves(arm: ArmModel, rng: np.random.Generator, duration_s: float) -> list[Move]:
    """Random point-to-point moves inside 60 % of the joint ranges."""
    lo, hi = arm.lower(), arm.upper()
    mid, half = 0.5 * (lo + hi), 0.3 * (hi - lo)
    half = np.minimum(half, 1.2)
    moves = [
        Move(mid + rng.uniform(-1, 1, arm.dof) * half, float(rng.uniform(0.15, 0.5)))
        for _ in range(max(4, int(duration_s)))
    ]
    return moves


def _run(
    arm: ArmModel, moves: list[Move], effects: RobotEffects, duration_s: float
) -> tuple[Array, Array, Array]:
    """Commanded and link-side joints."""
    q0 = 0.5 * (arm.lower() + arm.upper())
    ctrl = RobotController(
        q0=q0,
        vmax=arm.config.velocity_limits(),
        amax=np.array([j.acceleration_rad_s2 for j in arm.config.joints]),
        settings=ControllerSettings(require_override=False),
        effects=effects,
        gravity_torque=gravity_function(arm),
    )
    for mv in moves:
        ctrl.command(mv)
    n = round(duration_s / STEP_S) + 1
    t: Array = np.arange(n, dtype=np.float64) * STEP_S
    q_cmd = np.empty((n, arm.dof))
    q_link = np.empty((n, arm.dof))
    for k in range(n):
        ctrl.step(round(t[k] * 1e9))
        q_cmd[k] = ctrl.q_cmd
        q_link[k] = ctrl.link_angles()
    offset = np.asarray(effects.joint_offset_rad, dtype=float)
    if offset.size:
        q_link = q_link + offset[None, : arm.dof]
    return t, q_cmd, q_link


def simulate(
    arm: ArmModel,
    moves: list[Move],
    effects: RobotEffects,
    timing: StreamTiming,
    duration_s: float,
    rng: np.random.Generator | None = None,
    noise_rad: float = NOISE_RAD,
    window_s: tuple[float, float] | None = None,
    quantum_rad: float = 0.0,
    frozen_joint: int | None = None,
) -> Recording:
    """Run ``moves`` with ``effects``; expected at 250 Hz on even steps, measured at
    250 Hz on odd steps (other instants), with timing effects and noise. With
    ``window_s`` the effects are present only inside that time window; the measured
    stream is rounded to ``quantum_rad`` steps (an encoder's counts) and the expected
    stream of ``frozen_joint`` held at its first value."""
    t, q_cmd, q_phys = _run(arm, moves, effects, duration_s)
    t_exp, q_exp = t[::2], q_cmd[::2]
    t_meas = t[1::2][:-1]
    delay = timing.latency_s + 1e-6 * timing.clock_drift_ppm * (t_meas - t_meas[0])
    q_meas = np.column_stack([np.interp(t_meas - delay, t, q_phys[:, j]) for j in range(arm.dof)])
    if window_s is not None:
        _, _, q_ideal = _run(arm, moves, RobotEffects(), duration_s)
        ideal = np.column_stack([np.interp(t_meas, t, q_ideal[:, j]) for j in range(arm.dof)])
        inside = ((t_meas >= window_s[0]) & (t_meas <= window_s[1]))[:, None]
        q_meas = np.where(inside, q_meas, ideal)
    if rng is not None and noise_rad > 0:
        q_meas = q_meas + rng.normal(0.0, noise_rad, q_meas.shape)
    if quantum_rad > 0:
        q_meas = np.round(q_meas / quantum_rad) * quantum_rad
    if frozen_joint is not None:
        q_exp = q_exp.copy()
        q_exp[:, frozen_joint] = q_exp[0, frozen_joint]
    names = [f"q{i + 1}_rad" for i in range(arm.dof)]
    return Recording(t_exp, q_exp, t_meas, q_meas, names)


def effects_of(case: Case, dof: int) -> tuple[RobotEffects, StreamTiming]:
    """The simulator effects and the stream timing of a case's truth."""
    tr = case.truth

    def one_or_per_joint(name: str) -> float | tuple[float, ...]:
        v = tr.get(name, 0.0)
        return tuple(float(x) for x in v) if isinstance(v, list) else float(v)  # type: ignore[arg-type]

    offset = tr.get("joint_offset")
    eff = RobotEffects(
        servo_lag_s=one_or_per_joint("servo_lag"),
        backlash_rad=one_or_per_joint("backlash"),
        gravity_compliance_rad_per_nm=one_or_per_joint("gravity_sag"),
        joint_offset_rad=tuple(float(v) for v in offset) if offset is not None else (),  # type: ignore[attr-defined]
    )
    timing = StreamTiming(
        latency_s=float(tr.get("latency", 0.0)),  # type: ignore[arg-type]
        clock_drift_ppm=float(tr.get("clock_drift", 0.0)),  # type: ignore[arg-type]
    )
    return eff, timing


def _draw(name: str, band: str, rng: np.random.Generator, dof: int) -> object:
    lo, hi = BANDS[name][band]
    mag = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    if name == "joint_offset":
        v = np.zeros(dof)
        joints = rng.choice(dof, size=int(rng.integers(1, 4)), replace=False)
        v[joints] = mag * rng.choice([-1.0, 1.0], size=len(joints))
        return v.tolist()
    if name == "clock_drift":
        return mag * float(rng.choice([-1.0, 1.0]))
    return mag


def bench_cases(seed0: int, dof: int = 6, quick: bool = False) -> list[Case]:
    """The case list: each effect at three magnitudes, three effects present only in
    part of the run, pairs of effects, and null recordings. ``seed0`` picks the set
    (development and scored sets use disjoint seeds)."""
    rng = np.random.default_rng(seed0)
    cases: list[Case] = []
    seed = seed0 * 1000
    names = list(BANDS)
    bands = ["low", "high"] if quick else ["low", "mid", "high"]
    for name in names:
        for band in bands:
            seed += 1
            cases.append(Case(f"{name}/{band}", seed, {name: _draw(name, band, rng, dof)}))
    for name in [] if quick else ["joint_offset", "latency", "servo_lag"]:
        seed += 1
        a = float(rng.uniform(5.0, 12.0))
        cases.append(
            Case(f"{name}/partial", seed, {name: _draw(name, "mid", rng, dof)}, (a, a + 10.0))
        )
    pairs = 4 if quick else 10
    for _ in range(pairs):
        seed += 1
        a, b = rng.choice(names, size=2, replace=False)
        if {a, b} == {"latency", "servo_lag"}:
            b = "backlash"
        cases.append(
            Case(
                f"{a}+{b}",
                seed,
                {a: _draw(a, "mid", rng, dof), b: _draw(b, "high", rng, dof)},
            )
        )
    for i in range(3 if quick else 10):
        seed += 1
        cases.append(Case(f"null/{i}", seed))
    # What logs do to the streams: encoders of 14 and 16 bits (one count 3.8e-4 and
    # 9.6e-5 rad, against the 1e-4 rad noise), and a setpoint that stopped updating.
    for bits in (14, 16):
        q = 2.0 * np.pi / 2**bits
        seed += 1
        cases.append(Case(f"quantised{bits}/null", seed, quantum_rad=q))
        seed += 1
        lat = {"latency": _draw("latency", "mid", rng, dof)}
        cases.append(Case(f"quantised{bits}/latency", seed, lat, quantum_rad=q))
    for i in range(1 if quick else 3):
        seed += 1
        joint = int(rng.integers(0, dof))
        cases.append(Case(f"frozen/null/{i}", seed, frozen_joint=joint))
    seed += 1
    offset = _draw("joint_offset", "mid", rng, dof)
    assert isinstance(offset, list)
    still = [j for j in range(dof) if offset[j] == 0.0]  # _draw offsets 1-3 joints
    frozen = int(rng.choice(still))
    cases.append(Case("frozen/joint_offset", seed, {"joint_offset": offset}, frozen_joint=frozen))
    # Physics that differs joint by joint: a servo lag of its own on every joint
    # (8-60 ms), backlash on one or two joints of different widths, and a gravity
    # compliance of its own on each sagging joint (2 and 3).
    for i in range(1 if quick else 2):
        seed += 1
        lags = np.exp(rng.uniform(np.log(0.008), np.log(0.06), dof)).tolist()
        cases.append(Case(f"servo_lag/per_joint/{i}", seed, {"servo_lag": lags}))
        seed += 1
        widths = np.zeros(dof)
        joints = rng.choice(dof, size=int(rng.integers(1, 3)), replace=False)
        widths[joints] = np.exp(rng.uniform(np.log(2e-3), np.log(2e-2), len(joints)))
        cases.append(Case(f"backlash/joints/{i}", seed, {"backlash": widths.tolist()}))
        seed += 1
        compliance = np.zeros(dof)
        compliance[[1, 2]] = np.exp(rng.uniform(np.log(1e-4), np.log(1e-3), 2))
        cases.append(Case(f"gravity_sag/joints/{i}", seed, {"gravity_sag": compliance.tolist()}))
    return cases


def load_arm(robot: Path = DEFAULT_ROBOT) -> ArmModel:
    """The bench's arm."""
    return ArmModel.from_config(load_robot_config(robot))
