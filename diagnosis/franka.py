"""The Franka Emika Panda identification log (../shared/data/franka_panda_ident_traj1,
Gaz et al. RA-L 2019) as the two tables of the diagnosis contract.

Expected: the commanded trajectory, ``gen_q0.txt`` plus the trapezoidal integral of
the commanded joint velocities ``gen_dq.txt`` over ``gen_time.txt``. Measured:
``rbt_log/exciting_traj_positions.txt`` and ``exciting_traj_torques.txt`` (the joint
torque sensors, ``tau<j>_nm``) at ``rbt_log/exciting_traj_time.txt``. The
files hold one number per line, seven per sample.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from diagnosis.table import JointTable

__all__ = ["franka_tables"]

DOF = 7


def _numbers(path: Path) -> np.ndarray:
    return np.loadtxt(path, dtype=float).ravel()


def franka_tables(folder: Path) -> tuple[JointTable, JointTable]:
    """(expected, measured) tables of the log in ``folder``."""
    names = [f"q{i + 1}_rad" for i in range(DOF)]
    t_cmd = _numbers(folder / "gen_time.txt")
    dq = _numbers(folder / "gen_dq.txt").reshape(-1, DOF)
    q0 = _numbers(folder / "gen_q0.txt")
    n = min(len(t_cmd), len(dq))
    t_cmd, dq = t_cmd[:n], dq[:n]
    steps = 0.5 * (dq[1:] + dq[:-1]) * np.diff(t_cmd)[:, None]
    q_cmd = q0[None, :] + np.vstack([np.zeros((1, DOF)), np.cumsum(steps, axis=0)])
    log = folder / "rbt_log"
    t_meas = _numbers(log / "exciting_traj_time.txt")
    q_meas = _numbers(log / "exciting_traj_positions.txt").reshape(-1, DOF)
    tau = _numbers(log / "exciting_traj_torques.txt").reshape(-1, DOF)
    m = min(len(t_meas), len(q_meas), len(tau))
    t_meas, q_meas, tau = t_meas[:m], q_meas[:m], tau[:m]
    keep = np.concatenate([[True], np.diff(t_meas) > 0])  # the contract: t_s increases
    exp = JointTable(t_cmd, names, q_cmd, path=str(folder / "gen_dq.txt"))
    torques = [f"tau{i + 1}_nm" for i in range(DOF)]
    meas = JointTable(
        t_meas[keep],
        names + torques,
        np.hstack([q_meas, tau])[keep],
        path=str(log / "exciting_traj_positions.txt"),
    )
    return exp, meas
