"""A recorded Kinect skeleton stream played into a cell drives its virtual parts: the
skeleton player publishes the stream's take and place gestures (the depth tracker's
detector, [HRI-3D] section 5) and the AR overlay, its own process on the bus, creates a
part at the take and places it at the place. The stream is real MSRC-12 joints: the
take of subject p21 (elbows at about 80 deg, upper arms level) followed by the first
stretched-arm lift of subject p06, one after the other in one file."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from pathlib import Path

import pytest

from bus import ZenohBus
from bus.messages import ArEvent, GestureEvent
from sensors.kinect_recordings import load_skeleton_recording
from tools.bench.gesture_evaluate import lift_labels

from ..cells import cell_toml
from ..conftest import SHARED_DATA, copy_robot, launched_cell, wait_until

MSRC = SHARED_DATA / "msrc12_kinectv1"


def _window(path: Path, start_s: float, end_s: float) -> list[list[str]]:
    """The file's rows (Kinect v1 text, microsecond stamps) from start_s to end_s."""
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    t0 = int(rows[0][0])
    return [r for r in rows if start_s <= (int(r[0]) - t0) / 1e6 <= end_s]


def _in_order(seq: list[str], first: str, then: str) -> bool:
    """Whether ``then`` occurs somewhere after an occurrence of ``first``."""
    return first in seq and then in seq[seq.index(first) + 1 :]


def _take_then_place(out: Path) -> None:
    take = _window(MSRC / "P1_1_1_p21.csv", 14.0, 17.5)  # its take fires near 15.3 s
    first_lift = lift_labels(load_skeleton_recording(MSRC / "P1_1_1_p06.csv"))[0]
    lift = _window(MSRC / "P1_1_1_p06.csv", first_lift[1] - 0.5, first_lift[2] + 0.3)
    t, rows = 0, []
    for part in (take, lift):
        base = int(part[0][0])
        for r in part:
            rows.append(" ".join([str(t + int(r[0]) - base), *r[1:]]))
        t = t + int(part[-1][0]) - base + 33_000
    out.write_text("\n".join(rows) + "\n")


@pytest.mark.timeout(240)
def test_a_played_stream_takes_and_places_a_virtual_part(
    tmp_path: Path,
    port: int,
    write_config: Callable[..., Path],
    client_bus: Callable[[str, str], ZenohBus],
) -> None:
    if not MSRC.is_dir():
        pytest.skip(f"{MSRC} is absent: no recorded stream to play")
    _take_then_place(tmp_path / "person.csv")
    copy_robot(tmp_path)
    endpoint = f"tcp/127.0.0.1:{port}"
    # The sensor 2 m behind the robot base, 1 m up, looking along +x (Kinect y up -> z).
    services = {
        "player": f"""
            kind = "skeleton_player"
            file = "person.csv"
            frame_id = "base"
            sensor_xyz_m = [-2.0, 0.0, 1.0]
            sensor_rpy_rad = [{math.pi / 2}, 0.0, {math.pi / 2}]
            loop = true
        """,
        "ar": """
            kind = "ar_overlay"
            robot = "robots/arm.toml"
        """,
    }
    cfg = write_config(cell_toml("rg", endpoint, services))
    lock = threading.Lock()
    gestures: list[GestureEvent] = []
    events: list[ArEvent] = []

    def keep(store: list, m: object) -> None:  # type: ignore[type-arg]
        with lock:
            store.append(m)

    bus = client_bus("rg", endpoint)
    bus.subscribe(bus.key("human/gestures"), GestureEvent, lambda _k, m: keep(gestures, m))
    bus.subscribe(bus.key("ar/events"), ArEvent, lambda _k, m: keep(events, m))

    def seen() -> bool:
        with lock:
            return _in_order([g.gesture for g in gestures], "take", "place") and _in_order(
                [e.kind for e in events], "created", "placed"
            )

    # The stream loops, so a test client that joins the router after the first take
    # (the launcher starts the router and the player together) still sees one whole pass.
    with launched_cell(cfg, tmp_path / "logs"):
        wait_until(seen, 120, "a take then a place, and a part created then placed")
    with lock:
        said = [(g.gesture, g.hand) for g in gestures]
    assert {g for g, _ in said} <= {"take", "place"}, said
    assert all(g.frame_id == "base" for g in gestures)
