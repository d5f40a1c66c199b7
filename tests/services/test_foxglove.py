"""The live Foxglove service (kind ``foxglove``) in a running cell, with a client that
speaks the foxglove.websocket.v1 protocol itself (the ``websockets`` library, and the
protocol's JSON and binary frames read here): it finds the override and the scene
advertised, subscribes, and decodes both (the scene with Foxglove's own classes)."""

from __future__ import annotations

import asyncio
import json
import struct
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from bus import Codec, ZenohBus
from bus.messages import Heartbeat, SpeedOverride
from configs import CONFIGS_DIR

from ..cells import cell_toml
from ..conftest import copy_robot, launched_cell, wait_until

websockets = pytest.importorskip("websockets", reason="websockets is not installed")
pb = pytest.importorskip("foxglove_schemas_protobuf.SceneUpdate_pb2")


PROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


async def _client(url: str, topics: tuple[str, ...]) -> dict[str, tuple[float, bytes]]:
    """Connect, subscribe to ``topics`` once advertised; the first message of each with
    the seconds from connecting."""
    first: dict[str, tuple[float, bytes]] = {}
    # foxglove-sdk's server names the protocol foxglove.sdk.v1, foxglove.websocket.v1's
    # successor: the same serverInfo, advertise, subscribe and MessageData frames
    async with websockets.connect(url, subprotocols=PROTOCOLS) as ws:
        t0 = time.monotonic()
        assert ws.subprotocol in PROTOCOLS
        channels: dict[str, int] = {}
        subs: dict[int, str] = {}
        while len(first) < len(topics):
            frame = await asyncio.wait_for(ws.recv(), timeout=20)
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    for ch in msg["channels"]:
                        channels[ch["topic"]] = ch["id"]
                    new = [t for t in topics if t in channels and channels[t] not in subs.values()]
                    for t in new:
                        sid = len(subs) + 1
                        subs[sid] = t
                        await ws.send(json.dumps({
                            "op": "subscribe",
                            "subscriptions": [{"id": sid, "channelId": channels[t]}],
                        }))  # fmt: skip
                continue
            if frame[0] == 0x01:  # MessageData: u8 op, u32 subscription, u64 log time, data
                (sid,) = struct.unpack_from("<I", frame, 1)
                topic = subs[sid]
                first.setdefault(topic, (time.monotonic() - t0, bytes(frame[13:])))
    return first


@pytest.mark.timeout(300)
def test_a_foxglove_client_sees_the_running_cell_and_its_scene(
    tmp_path: Path,
    port: int,
    write_config: Callable[..., Path],
    client_bus: Callable[[str, str], ZenohBus],
) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    copy_robot(tmp_path)
    (tmp_path / "safety.toml").write_text((CONFIGS_DIR / "safety.toml").read_text())
    services = {
        "sim": """
            robot = "robots/arm.toml"
            [[services.sim.people]]
            start_xy_m = [2.5, 0.0]
            end_xy_m = [1.2, 0.0]
            speed_m_s = 0.5
            start_s = 0.5
            [[services.sim.cameras]]
            name = "tiny"
            render_rgb = false
            fps = 15.0
            depth = { width = 80, height = 60, fx = 72.5, fy = 72.5, cx = 39.5, cy = 29.5 }
        """,
        "safety": """
            kind = "safety_supervisor"
            robot = "robots/arm.toml"
            skeletons_stream = "sim/truth/skeletons"
        """,
        "viz": """
            kind = "foxglove"
            port = 0
            [services.viz.scene]
            robot = "robots/arm.toml"
        """,
    }
    cfg = write_config(cell_toml("fx", endpoint, services, heartbeat_period_s=0.2))
    with launched_cell(cfg, tmp_path / "logs"):
        bus = client_bus("fx", endpoint)
        beats: dict[str, Heartbeat] = {}
        bus.subscribe(bus.key("health/*"), Heartbeat, lambda _k, h: beats.__setitem__(h.service, h))
        wait_until(lambda: "viz" in beats and {"sim", "safety"} <= set(beats), 150, "cell up")
        ws_port = beats["viz"].counts["port"]
        topics = (
            "hricell/fx/safety/speed_override",
            "hricell/fx/scene/truth",
            "hricell/fx/scene/entities",
        )
        first = asyncio.run(_client(f"ws://127.0.0.1:{ws_port}", topics))
    ov = Codec().decode(first[topics[0]][1], SpeedOverride)
    assert 0.0 <= ov.scale <= 1.0
    truth = pb.SceneUpdate.FromString(first[topics[1]][1])
    assert truth.entities and truth.entities[0].id.startswith("truth/")
    scene = pb.SceneUpdate.FromString(first[topics[2]][1])
    assert scene.entities and all(e.frame_id and e.id for e in scene.entities)
    print(
        {
            t.rsplit("/", 2)[-2] + "/" + t.rsplit("/", 1)[-1]: f"{s:.3f} s"
            for t, (s, _) in first.items()
        }
    )
