"""Joint torques in the MCAP mode: ``robot/joint_state.effort_nm`` against the expected
stream's efforts or the arm's inverse dynamics (:mod:`diagnosis.torque`), and what is
found as findings of ``robot/joint_state``."""

from __future__ import annotations

from diagnosis.diagnose import heldout_mask
from diagnosis.recording import Series
from diagnosis.torque import TorqueReport, torque_report
from kinematics import ArmModel

__all__ = ["MIN_TORQUE_SIGMA", "torque_diagnosis", "torque_findings"]

# N m: the least noise floor of a torque channel, for torques with no noise (a
# simulator's): below it the differences are the diagnosis's own velocity estimate
# against the simulator's, not an effect (docs/diagnose.md, "Torque channels").
MIN_TORQUE_SIGMA = 0.05


def torque_diagnosis(
    meas: Series, exp: Series | None, arm: ArmModel | None, start_ns: int
) -> TorqueReport:
    """The measured joint torques (``effort_nm``) against the expected stream's, or
    the arm's inverse dynamics of the measured motion."""
    assert meas.effort_nm is not None
    names = [f"tau{j + 1}_nm" for j in range(len(meas.names))]
    expected = None
    if exp is not None and exp.effort_nm is not None and exp.names == meas.names:
        expected = ((exp.t_ns - start_ns) / 1e9, exp.effort_nm)
    t_s = (meas.t_ns - start_ns) / 1e9
    return torque_report(
        t_s, meas.values, meas.effort_nm, names, heldout_mask, arm, expected, MIN_TORQUE_SIGMA
    )


def torque_findings(tr: TorqueReport) -> list[dict[str, object]]:
    """The joints' torque terms, the payload and the latency found, as findings of
    ``robot/joint_state``."""
    stream = "robot/joint_state"
    out: list[dict[str, object]] = [
        {"effect": "torque", "stream": stream, "channel": f.channel, "terms": f.as_json()["terms"]}
        for f in tr.fits
        if f.terms
    ]
    if tr.payload is not None:
        out.append({"effect": "payload", "stream": stream, **tr.payload.as_json()})
    if tr.latency_s is not None:
        value, lo, hi = tr.latency_s
        out.append(
            {
                "effect": "torque_latency",
                "stream": stream,
                "latency_s": {"value": value, "ci": [lo, hi]},
            }
        )
    return out
