"""Which key a ZenohBus subscription reports, across two real sessions: a subscription to
one key reports that key (taken from the subscription, not from each sample), a wildcard
reports each sample's own key; and the decoder a typed subscription keeps per type reads
as ``Codec.decode`` does."""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

from bus import BusConfig, Codec, RawSample, ZenohBus
from bus.codec import encoding_for
from bus.messages import FoxgloveTime, Heartbeat, RawImage

from ..conftest import wait_until

CELL = "keys"


def _beat(seq: int) -> Heartbeat:
    return Heartbeat(
        stamp_ns=seq + 1, service="s", kind="k", host="h", pid=1, seq=seq, uptime_s=0.0,
        period_s=0.5,
    )  # fmt: skip


def test_fixed_and_wildcard_subscriptions_report_the_published_keys(port: int) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    sub = ZenohBus(BusConfig(mode="peer", listen=(endpoint,), connect=()), CELL)
    pub = ZenohBus(BusConfig(mode="peer", connect=(endpoint,), listen=()), CELL)
    lock = threading.Lock()
    typed: list[tuple[str, int]] = []
    raw: list[RawSample] = []
    wild: list[tuple[str, int]] = []
    try:
        a, b = pub.key("health/a"), pub.key("health/b")

        def keep(out: list[tuple[str, int]]) -> Callable[[str, Heartbeat], None]:
            def cb(key: str, m: Heartbeat) -> None:
                with lock:
                    out.append((key, m.seq))

            return cb

        sub.subscribe(a, Heartbeat, keep(typed))
        sub.subscribe(sub.key("health/*"), Heartbeat, keep(wild))
        sub.subscribe_raw(b, raw.append)
        assert pub.wait_connected(10)

        def arrived() -> bool:
            pub.publish(a, _beat(0))
            pub.publish(b, _beat(1))
            with lock:
                return bool(typed) and bool(raw) and {k for k, _ in wild} == {a, b}

        wait_until(arrived, 10, "both keys through the fixed and the wildcard subscriptions")
        with lock:
            assert {k for k, _ in typed} == {a} and {s for _, s in typed} == {0}
            assert {k for k, _ in wild} == {a, b}
            assert all((k == a) == (s == 0) for k, s in wild)
        assert {r.key for r in raw} == {b}
        assert {r.encoding for r in raw} == {encoding_for(Heartbeat)}
        assert Codec().decode(raw[0].payload, Heartbeat) == _beat(1)
        assert raw[0].received_ns > 0
    finally:
        pub.close()
        sub.close()


def test_the_kept_decoder_reads_as_decode_for_json_and_protobuf_types() -> None:
    codec = Codec()
    beat = _beat(3)
    assert codec.decoder_of(Heartbeat)(codec.encode(beat)) == beat
    image = RawImage(
        stamp_ns=7, timestamp=FoxgloveTime.from_ns(7), frame_id="cam", width=2, height=1,
        encoding="16UC1", step=4,
        data=np.array([1, 2], "<u2").tobytes(),
    )  # fmt: skip
    payload = codec.encode(image)
    assert codec.decoder_of(RawImage)(payload) == codec.decode(payload, RawImage) == image
