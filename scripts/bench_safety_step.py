"""Time the safety core alone: two tracked people (15 body capsules each, plus spheres
for the joints no capsule covers) against the LR Mate's capsules.

Usage: .venv/bin/python scripts/bench_safety_step.py [--steps N]

Prints microseconds per call (median and p99) for: a cycle with a new joint state
(``step(now, joint_state=...)``, what runs at the supervisor rate), taking a new
skeleton message (``on_skeletons``, at the camera rate), and a cycle with both.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bus.messages import JointState, Person, SkeletonJoint, Skeletons
from kinematics import load_robot_config
from kinematics.body import standing_pose
from kinematics.robot_config import RobotConfig
from safety import SafetyConfig, SafetyCore, load_safety_config

ROOT = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000_000_000_000
PERIOD_NS = 10_000_000
Q = (0.0, 0.2, -0.1, 0.0, -0.5, 0.0)
QD = (0.5, 0.3, 0.2, 0.0, 0.1, 0.0)


def _person(track_id: int, x_m: float, y_m: float) -> Person:
    return Person(
        track_id=track_id,
        joints=tuple(
            SkeletonJoint(
                name=n,  # type: ignore[arg-type]
                position_m=(float(p[0] + x_m), float(p[1] + y_m), float(p[2])),
                velocity_m_s=(-0.5, 0.1, 0.0),
                covariance_m2=(1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 4e-4),
            )
            for n, p in standing_pose().items()
        ),
    )


def _stats(ns: list[int]) -> str:
    a = np.asarray(ns, dtype=float) / 1e3
    return f"median {np.median(a):6.1f}  p99 {np.percentile(a, 99):6.1f}"


def scenario(
    label: str, config: SafetyConfig, robot: RobotConfig, people: tuple[Person, ...], steps: int
) -> None:
    """Time one placement of the two people and print the figures."""
    names = tuple(j.name for j in robot.joints)
    core = SafetyCore(config, robot)
    k = 0

    def msgs(k: int) -> tuple[Skeletons, JointState]:
        t = T0 + k * PERIOD_NS
        return (
            Skeletons(stamp_ns=t, frame_id="base", people=people),
            JointState(stamp_ns=t, names=names, position_rad=Q, velocity_rad_s=QD),
        )

    for k in range(200):  # compile, let the limiter settle
        sk, js = msgs(k)
        core.step(sk.stamp_ns, skeletons=sk, joint_state=js)
    step_ns, ingest_ns, both_ns = [], [], []
    for n in range(steps):
        sk, js = msgs(200 + 2 * n)
        t = time.perf_counter_ns()
        core.on_skeletons(sk)
        ingest_ns.append(time.perf_counter_ns() - t)
        t = time.perf_counter_ns()
        out = core.step(js.stamp_ns, joint_state=js)
        step_ns.append(time.perf_counter_ns() - t)
        sk, js = msgs(201 + 2 * n)
        t = time.perf_counter_ns()
        out = core.step(js.stamp_ns, skeletons=sk, joint_state=js)
        both_ns.append(time.perf_counter_ns() - t)
    assert not core.status.faults, core.status.faults
    print(
        f"{label}: {len(core.arm.names)} robot capsules, scale {out.scale:.3f} ({out.reason})\n"
        f"  safety.step_us (new joint state)  {_stats(step_ns)}\n"
        f"  on_skeletons (new skeletons)      {_stats(ingest_ns)}\n"
        f"  step with both new                {_stats(both_ns)}"
    )


def main() -> None:
    """Run both scenarios."""
    parser = argparse.ArgumentParser(description="Time the safety core alone.")
    parser.add_argument("--steps", type=int, default=10000)
    args = parser.parse_args()
    robot = load_robot_config(ROOT / "configs/robots/lrmate200ib_opw.toml")
    config = load_safety_config(ROOT / "configs/safety.toml")
    scenario("near", config, robot, (_person(1, 1.8, 0.0), _person(2, 1.5, 0.8)), args.steps)
    scenario("far", config, robot, (_person(1, 3.5, 0.0), _person(2, 3.2, 0.8)), args.steps)


if __name__ == "__main__":
    main()
