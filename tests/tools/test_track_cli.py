"""``hricell track`` on real depth (URFD fall-01, ../shared/data): the person found in
every frame in the floor's frame, written as skeletons to an MCAP recording; a
recording's depth stream tracked the same way, to CSV rows; a running cell's camera
(a camera service replaying the frames) tracked live; bad input named."""

from __future__ import annotations

import csv
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from bus import Codec, RawSample, encoding_for
from bus.mcap_reader import RecordingReader
from bus.mcap_writer import McapRecorder
from bus.messages import Skeletons
from sensors import KINECT_V1_DEPTH, frame_messages

from ..cells import cell_toml
from ..conftest import REPO_ROOT, SHARED_DATA, launched_cell

URFD = SHARED_DATA / "urfd_fall01_cam0_depth" / "depth"
SCALE = str(6000 / 65535)  # URFD: depth_mm = 6000 P / 65535


def _track(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", "track", *args],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


@pytest.fixture
def urfd() -> Path:
    if not URFD.is_dir():
        pytest.skip(f"{URFD} is absent: no real depth frames to track")
    return URFD


def test_a_depth_folder_is_tracked_to_a_recording(urfd: Path, tmp_path: Path) -> None:
    out = tmp_path / "people.mcap"
    r = _track("--depth", str(urfd), "--depth-scale", SCALE, "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "the camera 0.96 m above it" in r.stdout  # the floor, as the bench finds it
    lines = [line for line in r.stdout.splitlines() if " s: " in line]
    assert len(lines) == 98
    codec = Codec()
    msgs = [
        codec.decode(m.data, Skeletons, m.encoding)
        for m in RecordingReader(out).messages()
        if m.key == "hricell/track/human/skeletons"
    ]
    assert len(msgs) == 98 and all(m.frame_id == "base" for m in msgs)
    found = sum(bool(m.people) for m in msgs)
    print(f"URFD fall-01: a person in {found} of 98 frames")
    assert found >= 90

    # the person walks toward the camera: their spine base comes nearer (base x)
    def x(m: Skeletons) -> float:
        return next(j.position_m[0] for j in m.people[0].joints if j.name == "spine_base")

    with_people = [m for m in msgs if m.people]
    assert x(with_people[0]) - x(with_people[-1]) > 0.5


def _recording(urfd: Path, out: Path) -> Path:
    """URFD frames 50-89 (the person well in view) as a recording's camera/front."""
    import cv2

    codec = Codec()
    w = McapRecorder(out)
    for i, path in enumerate(sorted(urfd.glob("*.png"))[50:90]):
        mm = (cv2.imread(str(path), cv2.IMREAD_UNCHANGED) * (6000 / 65535)).astype("uint16")
        stamp = 1_700_000_000_000_000_000 + i * 33_333_333
        for stream, msg in frame_messages("front", stamp, mm, KINECT_V1_DEPTH, None, None):
            w.write(
                RawSample(f"hricell/c/{stream}", codec.encode(msg), encoding_for(type(msg)), stamp)
            )
    w.close()
    return out


def test_a_recordings_depth_stream_to_csv_and_bad_input(urfd: Path, tmp_path: Path) -> None:
    rec = _recording(urfd, tmp_path / "cam.mcap")
    rows = tmp_path / "people.csv"
    r = _track("--mcap", str(rec), "--camera", "front", "--out", str(rows), "--quiet")
    assert r.returncode == 0, r.stderr
    assert "40 frames" in r.stdout
    with rows.open() as f:
        table = list(csv.DictReader(f))
    assert table[0].keys() == {"t_s", "track_id", "joint", "x_m", "y_m", "z_m", "confidence"}
    found = int(r.stdout.split("people in ")[1].split(",")[0])
    assert found >= 30 and len({row["t_s"] for row in table}) == found
    r = _track("--mcap", str(rec), "--camera", "side", "--out", str(tmp_path / "o.mcap"))
    assert r.returncode == 2 and "no camera/side/depth frames" in r.stderr
    r = _track("--depth", str(urfd), "--out", str(tmp_path / "o.txt"))
    assert r.returncode == 2 and "must be .mcap or .csv" in r.stderr
    r = _track("--mcap", str(rec), "--out", str(tmp_path / "o.mcap"))
    assert r.returncode == 2 and "--camera" in r.stderr


@pytest.mark.timeout(240)
def test_a_running_cells_camera_is_tracked_live(
    urfd: Path, tmp_path: Path, port: int, write_config: Callable[..., Path]
) -> None:
    """A camera service replays the frames into a cell (its own process, a real zenoh
    router); ``hricell track --live`` joins the cell's bus and tracks what arrives."""
    _recording(urfd, tmp_path / "cam.mcap")
    endpoint = f"tcp/127.0.0.1:{port}"
    services = {
        "front": """
            kind = "camera"
            source = "replay"
            name = "front"
            file = "cam.mcap"
            loop = true
        """
    }
    cfg = write_config(cell_toml("lv", endpoint, services))
    out = tmp_path / "live.mcap"
    with launched_cell(cfg, tmp_path / "logs"):
        r = _track(
            "--live", "front", "--connect", endpoint, "--cell", "lv", "--seconds", "3",
            "--out", str(out), "--quiet",
        )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "taking 3 s of camera/front/depth from cell 'lv'" in r.stdout
    frames = int(r.stdout.split(f"{out}: ")[1].split(" frames")[0])
    found = int(r.stdout.split("people in ")[1].split(",")[0])
    print(f"live: {frames} frames taken in 3 s, a person in {found}")
    # From where it joined to the recording's end: a loop's repeats are older, left out
    # (3 s is more than two passes of the 1.3 s recording) and said so.
    assert 10 <= frames <= 40 and found >= 0.75 * frames
    assert re.search(r"frames left out: \d+ late", r.stdout), r.stdout
    codec = Codec()
    keys = {m.key for m in RecordingReader(out).messages()}
    assert "hricell/lv/human/skeletons" in keys
    skeletons = [
        codec.decode(m.data, Skeletons, m.encoding)
        for m in RecordingReader(out).messages()
        if m.key == "hricell/lv/human/skeletons"
    ]
    assert len(skeletons) == frames


def test_live_without_a_cell_says_so(tmp_path: Path, port: int) -> None:
    r = _track(
        "--live", "front", "--connect", f"tcp/127.0.0.1:{port}", "--seconds", "0.5",
        "--out", str(tmp_path / "x.mcap"),
    )  # fmt: skip
    assert r.returncode == 2 and "camera/front/depth: no frames with camera_info" in r.stderr
