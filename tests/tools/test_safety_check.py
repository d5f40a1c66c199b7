"""``hricell safety-check``: recorded skeleton streams against the simulated robot cycle
under the safety core (real recordings, a synthetic walk-in, MCAP input, bad files)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from bus.base_bus import RawSample
from bus.codec import Codec, encoding_for
from bus.mcap_writer import McapRecorder
from bus.messages import Person, SkeletonJoint, Skeletons
from kinematics.body import standing_pose
from safety import load_safety_config
from tools.cli import main
from tools.safety_check import CheckSettings, Placement, load_skeleton_stream, run_check
from tools.safety_check.command import DEFAULT_CONFIG, DEFAULT_ROBOT
from tools.safety_check.streams import SkeletonStream, causal_velocities

from ..conftest import write_kinect_v1

#: Short excerpts of the real recordings (one of each layout and the close-up one).
REAL = (
    "labanotation_kinectv2/Ges05_demopoint.csv",
    "labanotation_kinectv2/KinectReader_joints.csv",
    "msrc12_kinectv1/P1_1_1_p06.csv",
)


def _walk_in(
    start_x: float = 2.5, end_x: float = 0.35, speed: float = 1.0, rate_hz: float = 30.0
) -> list[Skeletons]:
    """A standing adult walking along -x toward the robot, then standing there; stamps
    from 0, velocities as a tracker would report them."""
    pose = standing_pose()
    walk_s = (start_x - end_x) / speed
    msgs = []
    for i in range(int((walk_s + 2.0) * rate_hz)):
        t = i / rate_hz
        x = max(start_x - speed * t, end_x)
        v = -speed if x > end_x else 0.0
        joints = tuple(
            SkeletonJoint(
                name=name,  # type: ignore[arg-type]
                position_m=(x - float(p[0]), -float(p[1]), float(p[2])),  # facing -x
                velocity_m_s=(v, 0.0, 0.0),
            )
            for name, p in pose.items()
        )
        msgs.append(
            Skeletons(
                stamp_ns=int(t * 1e9),
                frame_id="base",
                people=(Person(track_id=1, joints=joints),),
                source="walk",
            )
        )
    return msgs


def _write_mcap(path: Path, msgs: list[Skeletons], t0_ns: int = 1_700_000_000_000_000_000) -> Path:
    rec = McapRecorder(path)
    codec = Codec()
    try:
        for m in msgs:
            m = msgspec.structs.replace(m, stamp_ns=m.stamp_ns + t0_ns)
            rec.write(
                RawSample(
                    key="hricell/cell1/human/skeletons",
                    payload=codec.encode(m),
                    encoding=encoding_for(Skeletons),
                    received_ns=m.stamp_ns + 30_000_000,
                )
            )
    finally:
        rec.close()
    return path


def _run_cli(tmp_path: Path, *args: str) -> tuple[int, dict[str, object]]:
    out = tmp_path / "check.json"
    code = main(["safety-check", *args, "--json", str(out)])
    return code, json.loads(out.read_text())


def test_real_recordings_have_no_violations(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    files = [str(shared_data / f) for f in REAL]
    code, doc = _run_cli(tmp_path, *files, "--max-seconds", "4")
    assert code == 0, capsys.readouterr().err
    rows = doc["recordings"]
    assert isinstance(rows, list) and len(rows) == len(REAL)
    table = capsys.readouterr().out
    for row in rows:
        assert row["name"] in table
        assert row["violations"] == 0
        assert row["duration_s"] == pytest.approx(4.0, abs=0.02)
        # The default placement: the person's mean spine base 1.3 m in front.
        assert row["person_distance_m"] == pytest.approx(1.3, abs=0.05)
        # Arms reach toward the cell; nobody is inside the arm and nobody is far away.
        assert 0.0 < row["min_separation_m"] < 1.0
        assert row["min_margin_m"] is None or row["min_margin_m"] >= 0.0
        # The limiter starts latched: held 0.5 s before it rises.
        assert row["time_stopped_s"] >= 0.5
        assert row["time_stopped_s"] + row["time_slowed_s"] <= row["duration_s"] + 0.011
        assert row["skipped_rows"] == 0
        # the same cycle with nobody in the cell finishes at least as many moves
        assert row["moves_per_min_alone"] > 0
        assert row["moves_per_min"] <= row["moves_per_min_alone"]
        assert row["productivity"] == pytest.approx(
            row["moves_per_min"] / row["moves_per_min_alone"], abs=0.002
        )


def test_closer_placement_moves_the_person(shared_data: Path) -> None:
    path = shared_data / REAL[0]
    far = load_skeleton_stream(path)
    near = load_skeleton_stream(path, Placement(distance_m=0.9))
    shifted = load_skeleton_stream(path, Placement(offset_m=(-0.4, 0.0, 0.0)))
    assert far.person_distance_m == pytest.approx(1.3, abs=1e-3)
    assert near.person_distance_m == pytest.approx(0.9, abs=1e-3)
    assert shifted.person_distance_m == pytest.approx(0.9, abs=0.02)
    # Feet on the floor (median over the frames), head at an adult's height.
    head = [m.people[0].joint("head") for m in far.messages if m.people]
    assert 1.4 < float(np.median([h.position_m[2] for h in head if h])) < 1.9


def test_walk_into_the_robot_stops_it_without_violations(tmp_path: Path) -> None:
    stream = SkeletonStream(name="walk", path="-", layout="synthetic", messages=_walk_in())
    res = run_check(stream, load_safety_config(DEFAULT_CONFIG), DEFAULT_ROBOT)
    assert res.violations == 0
    assert res.min_separation_m is not None and res.min_separation_m < 0.3
    assert res.min_margin_m is not None and res.min_margin_m >= 0.0
    # Standing right at the table: the robot stays stopped once the person arrives.
    assert res.time_stopped_s > 2.0
    assert res.stops >= 1 or res.time_stopped_s > 0.5 + 2.0


def test_mcap_input_matches_the_same_stream(tmp_path: Path) -> None:
    msgs = _walk_in(end_x=0.8)
    mcap = _write_mcap(tmp_path / "walk.mcap", msgs)
    stream = load_skeleton_stream(mcap)
    assert stream.layout == "mcap" and len(stream.messages) == len(msgs)
    assert stream.messages[0].stamp_ns == 0
    settings = CheckSettings(max_seconds=3.0)
    config = load_safety_config(DEFAULT_CONFIG)
    from_mcap = run_check(stream, config, DEFAULT_ROBOT, settings)
    direct = run_check(
        SkeletonStream(name="walk", path="-", layout="synthetic", messages=msgs),
        config,
        DEFAULT_ROBOT,
        settings,
    )
    assert from_mcap.violations == direct.violations == 0
    assert from_mcap.min_separation_m == pytest.approx(direct.min_separation_m, abs=1e-9)
    assert from_mcap.time_stopped_s == pytest.approx(direct.time_stopped_s)


def test_malformed_file_exit_2_and_the_good_file_is_still_checked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = write_kinect_v1(tmp_path / "good.csv", frames=60)
    bad = tmp_path / "bad.csv"
    bad.write_text("depth_bin_lo_mm,depth_bin_hi_mm\n1,2\n")
    not_mcap = tmp_path / "cut.mcap"
    not_mcap.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    code, doc = _run_cli(tmp_path, str(bad), str(good), str(not_mcap))
    assert code == 2
    err = capsys.readouterr()
    lines = [ln for ln in err.err.splitlines() if ln.strip()]
    bad_lines = [ln for ln in lines if ln.startswith(str(bad))]
    assert len(bad_lines) == 1 and "no valid skeleton line" in bad_lines[0]
    mcap_lines = [ln for ln in lines if ln.startswith(str(not_mcap))]
    assert len(mcap_lines) == 1 and "human/skeletons" in mcap_lines[0]
    assert "2 file(s) could not be checked" in err.err
    assert "good" in err.out
    rows = doc["recordings"]
    assert isinstance(rows, list) and [r["name"] for r in rows] == ["good"]
    assert {f["path"] for f in doc["failed"]} == {str(bad), str(not_mcap)}  # type: ignore[union-attr]


def test_malformed_rows_are_counted_and_skipped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_kinect_v1(tmp_path / "p.csv", frames=60)
    lines = path.read_text().splitlines()
    lines[20] = lines[20].replace("1.000000", "x", 1)  # a value that is not a number
    lines[30] = " ".join(lines[30].split()[:-3])  # a short row
    lines.insert(40, lines[39])  # a repeated timestamp
    path.write_text("\n".join(lines) + "\n")
    code, doc = _run_cli(tmp_path, str(path))
    assert code == 0
    (row,) = doc["recordings"]  # type: ignore[misc]
    assert row["skipped_rows"] == 3
    err = capsys.readouterr().err
    assert f"skipped: {path}:21:" in err and "not a number" in err
    assert f"skipped: {path}:31:78:" in err
    assert f"skipped: {path}:41:1: timestamp does not increase" in err


def test_mcap_skeletons_outside_the_base_frame_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    msgs = [msgspec.structs.replace(m, frame_id="kinect") for m in _walk_in()[:5]]
    mcap = _write_mcap(tmp_path / "k.mcap", msgs)
    code, doc = _run_cli(tmp_path, str(mcap))
    assert code == 2 and doc["recordings"] == []
    (line,) = capsys.readouterr().err.strip().splitlines()[:1]
    assert line.startswith(f"{mcap}:hricell/cell1/human/skeletons.frame_id: 'kinect'")


def test_causal_velocities_use_only_the_past() -> None:
    t = np.array([0, 33_000_000, 66_000_000, 500_000_000], dtype=np.int64)
    pos = np.zeros((4, 2, 3))
    pos[:, 0, 0] = [0.0, 0.033, 0.099, 0.1]
    conf = np.ones((4, 2))
    conf[1, 1] = 0.0
    v = causal_velocities(t, pos, conf)
    assert v[0].tolist() == [[0.0] * 3] * 2  # nothing before the first frame
    assert v[1, 0, 0] == pytest.approx(1.0)
    assert v[2, 0, 0] == pytest.approx(2.0)  # the last interval, not a central average
    assert v[1, 1].tolist() == v[2, 1].tolist() == [0.0] * 3  # absent then or before
    assert v[3].tolist() == [[0.0] * 3] * 2  # over a 0.43 s gap: unknown


def test_truth_interpolates_between_frames() -> None:
    msgs = _walk_in()[:3]
    stream = SkeletonStream(name="w", path="-", layout="synthetic", messages=msgs)
    a, b = msgs[0].people[0].joints[0], msgs[1].people[0].joints[0]
    mid = stream.truth_at((msgs[0].stamp_ns + msgs[1].stamp_ns) // 2)
    assert mid is not None
    x = mid.people[0].joints[0].position_m[0]
    assert x == pytest.approx(0.5 * (a.position_m[0] + b.position_m[0]), abs=1e-6)
    assert stream.truth_at(-1) is None
    assert math.isclose(stream.duration_s, msgs[-1].stamp_ns / 1e9)


def test_the_simulators_exact_people_carry_no_tracker_uncertainty() -> None:
    """The demo judges the simulator's people (exact, no covariance) without the
    configured Z_d of a joint without a covariance; safety-check's recorded streams
    (measurements) keep it."""
    import numpy as np

    from bus.messages import Person, SkeletonJoint, Skeletons
    from configs import CONFIGS_DIR
    from kinematics import load_robot_config
    from kinematics.body import standing_pose
    from safety import load_safety_config
    from tools.safety_check.checker import Checker

    robot = load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml")
    config = load_safety_config(CONFIGS_DIR / "demo_safety.toml")
    truth = Skeletons(
        stamp_ns=1,
        frame_id="base",
        people=(
            Person(
                track_id=1,
                joints=tuple(
                    SkeletonJoint(name=n, position_m=(float(p[0]) + 0.9, float(p[1]), float(p[2])))  # type: ignore[arg-type]
                    for n, p in standing_pose().items()
                ),
            ),
        ),
    )
    q, qd = np.array([0.0, 0.2, -0.1, 0.0, -0.5, 0.0]), np.full(6, 0.3)
    measured = Checker(config, robot).pairs(Checker(config, robot).body(truth), q, qd)
    exact = Checker(config, robot, exact_truth=True)
    res = exact.pairs(exact.body(truth), q, qd)
    assert measured.human_uncertainty_m == config.ssm.unknown_position_uncertainty_m == 0.25
    assert res.human_uncertainty_m == 0.0
    assert res.override >= measured.override  # the same motion judged less strictly
