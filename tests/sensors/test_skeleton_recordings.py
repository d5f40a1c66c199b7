"""Kinect skeleton recordings: real files load, bad ones get file:line:column errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bus import Codec
from bus.messages import Skeletons
from sensors import SkeletonFileError, load_skeleton_recording
from services.skeleton_player import SkeletonPlayerCore, SkeletonPlayerSettings

from ..conftest import write_kinect_v1

REAL = {
    "msrc12_kinectv1": ("P1_1_1_p06.csv", "kinect_v1_msrc12", 20),
    "labanotation_kinectv2": ("Ges01_wavehand.csv", "kinect_v2_reader", 25),
}


@pytest.mark.parametrize("folder", sorted(REAL))
def test_real_recordings_load(shared_data: Path, folder: str) -> None:
    name, layout, joints = REAL[folder]
    rec = load_skeleton_recording(shared_data / folder / name)
    assert rec.layout == layout
    assert rec.positions_m.shape[1:] == (joints, 3)
    dt_ms = np.diff(rec.t_ns) / 1e6
    assert 30 < np.median(dt_ms) < 36  # ~30 Hz, as SOURCE.txt says
    present = rec.person_present()
    assert present.mean() > 0.9
    # Head above the spine base in every frame with a person (y is up in skeleton space).
    j = rec.joint_names
    head, base = j.index("head"), j.index("spine_base")
    assert np.all(rec.positions_m[present, head, 1] > rec.positions_m[present, base, 1])


def test_player_maps_into_the_cell_frame_and_encodes(tmp_path: Path) -> None:
    rec = load_skeleton_recording(write_kinect_v1(tmp_path / "p.csv"))
    settings = SkeletonPlayerSettings(
        file="p.csv",
        frame_id="base",
        sensor_xyz_m=(3.5, 0.0, 0.8),
        sensor_rpy_rad=(np.pi / 2, 0.0, -np.pi / 2),
    )
    core = SkeletonPlayerCore(rec, settings)
    assert core.message(0, stamp_ns=1).people == ()  # no skeleton in the first frames
    msg = core.message(50, stamp_ns=123)
    head = msg.people[0].joint("head")
    assert head is not None
    # 2.5 m in front of a sensor at x = 3.5 looking along -x; 0.62 m above its 0.8 m height.
    np.testing.assert_allclose(head.position_m, (1.0, 0.0, 1.42), atol=1e-9)
    assert Codec().decode(Codec().encode(msg), Skeletons) == msg
    hand = msg.people[0].joint("hand_right")
    assert hand is not None and abs(hand.velocity_m_s[2]) > 0.05  # the arm is moving up/down


@pytest.mark.parametrize(
    ("text", "where", "words"),
    [
        (
            "100 " + " ".join(["0"] * 80) + "\n200 " + " ".join(["0"] * 79) + "\n",
            ":2:80:",
            "80 columns",
        ),
        ("100 " + " ".join(["0"] * 79) + " x\n", ":1:81:", "'x' is not a number"),
        (
            "100 " + " ".join(["0"] * 80) + "\n50 " + " ".join(["0"] * 80) + "\n",
            ":2:1:",
            "does not increase",
        ),
        ("1," + ",".join(["0"] * 99) + ",\n", ":1:100:", "Kinect v2"),
        ("100 " + " ".join(["nan"] * 80) + "\n", ":1:2:", "not finite"),
    ],
)
def test_malformed_files_name_line_and_column(
    tmp_path: Path, text: str, where: str, words: str
) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(SkeletonFileError) as info:
        load_skeleton_recording(p)
    assert where in str(info.value) and words in str(info.value)
