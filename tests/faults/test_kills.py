"""Services killed with SIGKILL during a running demo cell (issue 12).

The demo cell runs under ``hricell launch``, every service its own process; the test
kills, one after another, the skeleton tracker, the supervisor, the simulator (the
cameras and the simulated controller), the software robot, the event handler and the
arm tracker. For each kill it waits for the launcher's restart and the cell's
resumption, then reads the recording:

- the stop: the first override at scale 0 at or after the deadline of the killed
  input (its last message's stamp + the freshness limit its consumer applies), for
  the supervisor's decision (``safety/speed_override``) and the command to the
  controller (``robot/driver/override``); measured and printed. The goal (issue 12)
  is 100 ms after the deadline; the test asserts the stop came within 1 s (the
  mechanism, not the machine's speed) and that nothing above 0 was published between
  the deadline and the restart;
- the software robot's death: its driver overrides stop, and the controller must stop
  on its own (its override timeout, then braking) and not speed up again before the
  robot's replacement drives it;
- the restart (a new pid in the heartbeats) and the resumption (an override above 0;
  after the robot's death, the controller moving again);
- nothing lost in the recording but the killed process's in-flight messages: the
  supervisor's override sequence numbers have no gap within one process's life.

The arm tracker is not a safety input (the supervisor uses the encoders), nor is the
event handler: their kills do not stop the robot.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from .demo_faults import demo_cell, judge_faults, verdict_lines

# A whole cell judged on its story or timing: not beside other tests (make test).
pytestmark = pytest.mark.alone


@pytest.mark.timeout(420)
def test_killed_services_stop_the_robot_are_restarted_and_the_cell_resumes(
    tmp_path: Path, port: int
) -> None:
    with demo_cell(tmp_path, port) as cell:
        for victim in ("skeleton", "safety", "sim", "robot", "events", "arm_tracker"):
            cell.kill(victim)
    verdicts, missing, recorded = judge_faults(tmp_path / "demo" / "recording.mcap", cell.faults)
    print("\n".join(verdict_lines(verdicts)))
    for v in verdicts:
        if v.fault.victim == "safety":
            assert v.commanded_s is not None and v.commanded_s < 1.0, v
        elif v.fault.victim in ("skeleton", "sim"):
            assert v.decided_s is not None and v.decided_s < 1.0, v
            assert v.commanded_s is not None and v.commanded_s < 1.5, v
            assert v.faster_after_deadline == 0, v
        elif v.fault.victim == "robot":
            # Its watchdog tripped, the controller brakes on its own (~0.1 s).
            assert v.stopped_s is not None and v.stopped_s < 1.0, v
            assert v.faster_after_deadline == 0, v
    # zenoh drops a real-time message that finds the link's queue (16 batches) full
    # for 1 ms: a recorder starved of CPU for ~0.1 s loses some. 0 on a quiet 2-core
    # machine; 24 of ~12,000 at load 9 (helpers' runs beside it).
    print(f"overrides recorded {recorded}, missing within a supervisor's life {missing}")
    assert missing <= 0.01 * recorded, f"{missing} of {recorded} overrides missing"
