"""A hung service (process alive, heartbeat stopped) is stopped and restarted (issue 25).

The rules are a pure state machine (services/launcher/liveness.py), tested here with
made-up times; one real cell checks the whole path: a health monitor frozen with
SIGSTOP is found by its missing heartbeat, stopped and restarted as a new process.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import ConfigError, ZenohBus
from bus.messages import Heartbeat
from services.cellconfig import RestartPolicy, load_cell_config
from services.launcher import Launcher, Liveness, RestartTracker

from ..cells import cell_toml
from ..conftest import hricell, wait_until

S = 1_000_000_000  # ns per second


def beat(service: str, pid: int, status: str = "ok") -> Heartbeat:
    return Heartbeat(
        stamp_ns=0,
        service=service,
        kind="health_monitor",
        host="a",
        pid=pid,
        seq=0,
        uptime_s=0.0,
        period_s=0.1,
        status=status,  # type: ignore[arg-type]
    )


def watched(timeout_s: float = 1.0, start_s: float = 10.0) -> Liveness:
    live = Liveness(timeout_s, start_s)
    live.watch("mon", 100, started_ns=0)
    return live


def router_beats(live: Liveness, from_ns: int, to_ns: int) -> list[tuple[int, str]]:
    """The router's heartbeats every 0.1 s in [from_ns, to_ns]; (ns, reason) of reports."""
    out = []
    for t in range(from_ns, to_ns + 1, S // 10):
        live.step(beat("router_a", 7), t)
        out += [(t, h.reason) for h in live.due(t)]
    return out


def test_a_silent_child_is_due_once_after_the_timeout_while_others_beat() -> None:
    live = watched()
    live.step(beat("mon", 100), 1 * S)
    for t in range(11, 21):  # the router keeps beating every 0.1 s
        live.step(beat("router_a", 7), t * S // 10)
        assert live.due(t * S // 10) == [], t
    live.step(beat("router_a", 7), 2 * S + 1)
    (hung,) = live.due(2 * S + 1)
    assert (hung.instance, hung.pid) == ("mon", 100)
    assert hung.reason.startswith("heartbeat lost for 1.0")
    live.step(beat("router_a", 7), 3 * S)
    assert live.due(3 * S) == []  # reported once


def test_a_heartbeat_of_another_process_of_the_same_name_keeps_nobody_alive() -> None:
    live = watched()
    live.step(beat("mon", 100), 1 * S)
    for t in range(11, 31):  # a second launch's mon beats; ours does not
        live.step(beat("mon", 200), t * S // 10)
    assert [h.pid for h in live.due(3 * S)] == [100]


def test_nobody_is_due_when_every_heartbeat_stops_at_once() -> None:
    # The launcher's own link to the bus is gone, not its children.
    live = watched()
    live.watch("people", 101, started_ns=0)
    live.step(beat("mon", 100), 1 * S)
    live.step(beat("people", 101), 1 * S)
    assert live.due(100 * S) == []


def test_after_a_lull_of_every_heartbeat_each_child_gets_the_whole_timeout_again() -> None:
    # The bus was away for 10 s; the router's first heartbeat back condemns nobody,
    # though mon's last one is 10 s old: mon's own may be a moment behind it.
    live = watched(timeout_s=1.0)
    live.step(beat("mon", 100), 1 * S)
    live.step(beat("router_a", 7), 1 * S)
    live.step(beat("router_a", 7), 11 * S)
    assert live.due(11 * S) == []
    for t in range(111, 121):
        live.step(beat("router_a", 7), t * S // 10)
        assert live.due(t * S // 10) == [], t
    live.step(beat("router_a", 7), 12 * S + 1)
    (hung,) = live.due(12 * S + 1)
    assert hung.reason.startswith("heartbeat lost for 11.0")


def test_a_child_alone_is_never_due() -> None:
    # Its own heartbeats are the only evidence that the bus works: its silence proves nothing.
    live = watched()
    live.step(beat("mon", 100), 1 * S)
    assert live.due(1000 * S) == []


def test_a_child_that_never_beat_gets_the_start_timeout() -> None:
    live = watched(timeout_s=1.0, start_s=10.0)
    assert router_beats(live, 0, 10 * S) == []
    assert router_beats(live, 10 * S + 1, 10 * S + 1) == [
        (10 * S + 1, "no heartbeat 10.0 s after its start")
    ]


def test_starting_counts_as_alive_and_keeps_the_start_timeout() -> None:
    live = watched(timeout_s=1.0, start_s=10.0)
    live.step(beat("mon", 100, "starting"), 1 * S)
    assert router_beats(live, 1 * S, 5 * S) == []  # silent 4 s while starting: compiling
    live.step(beat("mon", 100, "starting"), 5 * S)
    assert router_beats(live, 5 * S, 15 * S) == []
    ((_t, reason),) = router_beats(live, 15 * S + 1, 15 * S + 1)
    assert reason.startswith("heartbeat lost for 10.0 s while starting")


def test_after_its_first_ok_a_child_gets_the_heartbeat_timeout() -> None:
    live = watched(timeout_s=1.0, start_s=10.0)
    live.step(beat("mon", 100, "starting"), 1 * S)
    live.step(beat("mon", 100, "degraded"), 2 * S)
    live.step(beat("mon", 100, "starting"), 2 * S)  # not back to start-up
    assert router_beats(live, 2 * S, 3 * S) == []
    assert len(router_beats(live, 3 * S + 1, 3 * S + 1)) == 1


def test_zero_turns_a_timeout_off() -> None:
    live = Liveness(0.0, 0.0)
    live.watch("mon", 100, 0)
    live.watch("people", 101, 0)
    live.step(beat("mon", 100), 1 * S)
    assert router_beats(live, 1 * S, 100 * S) == []


def test_a_forgotten_process_is_not_reported_and_its_successor_starts_fresh() -> None:
    live = watched()
    live.step(beat("mon", 100), 1 * S)
    live.forget("mon", 100)
    live.watch("mon", 300, started_ns=4 * S)
    assert router_beats(live, 1 * S, 5 * S) == []  # 300 is within its start timeout
    assert live.watched() == [("mon", 300)]


def test_a_heartbeat_from_before_a_start_does_not_count() -> None:
    # A reused pid: a beat received before the process was started is not its.
    live = Liveness(1.0, 1.0)
    live.watch("mon", 100, started_ns=10 * S)
    live.step(beat("mon", 100), 9 * S)
    assert router_beats(live, 9 * S, 11 * S) == []
    ((_t, reason),) = router_beats(live, 11 * S + 1, 11 * S + 1)
    assert reason.startswith("no heartbeat")


def beats_and_cpu(
    live: Liveness, from_ns: int, to_ns: int, cpu_share: float
) -> list[tuple[int, str]]:
    """Router beats every 0.1 s and samples of mon's loop thread using ``cpu_share`` of a
    core from ``from_ns`` (its CPU 0 then); (ns, reason) of reports."""
    out = []
    for t in range(from_ns, to_ns + 1, S // 10):
        live.step(beat("router_a", 7), t)
        live.cpu("mon", 100, cpu_share * (t - from_ns) / S, t)
        out += [(t, h.reason) for h in live.due(t)]
    return out


def test_a_silent_child_whose_loop_thread_works_gets_the_start_timeout() -> None:
    # Compiling a kernel on first use, say: silent, but not hung.
    live = watched(timeout_s=1.0, start_s=10.0)
    live.step(beat("mon", 100), 1 * S)
    reports = beats_and_cpu(live, 1 * S, 12 * S, cpu_share=0.5)
    assert reports == [(11 * S + S // 10, "heartbeat lost for 10.1 s (its loop thread busy)")]


def test_a_silent_child_whose_loop_thread_is_idle_is_due_at_the_heartbeat_timeout() -> None:
    # Blocked for ever (a deadlock, a stopped process): no CPU on its loop thread.
    live = watched(timeout_s=1.0, start_s=10.0)
    live.step(beat("mon", 100), 1 * S)
    reports = beats_and_cpu(live, 1 * S, 3 * S, cpu_share=0.0)
    assert [t for t, _r in reports] == [2 * S + S // 10]


def test_a_busy_silent_child_is_due_a_timeout_after_its_loop_thread_stops_working() -> None:
    live = watched(timeout_s=1.0, start_s=10.0)
    live.step(beat("mon", 100), 1 * S)
    assert beats_and_cpu(live, 1 * S, 4 * S, cpu_share=0.5) == []
    # From 4 s its CPU stays at 1.5 s: idle over a whole timeout at 5 s.
    due_at = []
    for t in range(41, 61):
        live.step(beat("router_a", 7), t * S // 10)
        live.cpu("mon", 100, 1.5, t * S // 10)
        due_at += [t * S // 10 for _h in live.due(t * S // 10)]
    assert due_at == [5 * S]


def test_with_the_heartbeat_timeout_off_a_busy_child_is_never_due() -> None:
    live = watched(timeout_s=0.0, start_s=2.0)
    live.step(beat("mon", 100), 1 * S)
    assert beats_and_cpu(live, 1 * S, 10 * S, cpu_share=0.5) == []


# --- invariants over random heartbeat sequences -----------------------------------------

# (delay before the event in ms, who sends it: 0 our child, 1 a foreign process of the
# same name, 2 another service; status)
_events = st.lists(
    st.tuples(
        st.one_of(st.integers(0, 300), st.integers(0, 3000)),  # mostly beats, some lulls
        st.integers(0, 2),
        st.sampled_from(["starting", "ok", "degraded"]),
    ),
    max_size=60,
)


def _run(
    events: list[tuple[int, int, str]], foreign_as_other: bool = False
) -> list[tuple[int, str]]:
    """Feed ``events`` (child mon/100 watched from 0); return (event index, reason) of
    the reports."""
    live = Liveness(1.0, 2.0)
    live.watch("mon", 100, 0)
    t = 0
    out: list[tuple[int, str]] = []
    for i, (delay_ms, who, status) in enumerate(events):
        t += delay_ms * 1_000_000
        if who == 0:
            hb = beat("mon", 100, status)
        elif who == 1 and not foreign_as_other:
            hb = beat("mon", 200, status)
        else:
            hb = beat("router_a", 7, status)
        live.step(hb, t)
        out += [(i, h.reason) for h in live.due(t)]
    return out


@settings(max_examples=300, deadline=None)
@given(_events)
def test_invariants_of_the_liveness_rules(events: list[tuple[int, int, str]]) -> None:
    reports = _run(events)
    assert len(reports) <= 1  # each process is reported once
    # A process of the same name but another pid counts only as evidence that the bus
    # works, exactly as any other service's heartbeat.
    assert reports == _run(events, foreign_as_other=True)
    # Without anyone else's heartbeats nobody is reported.
    assert _run([e for e in events if e[1] == 0]) == []
    # Nobody is reported on the first heartbeat after a lull of every heartbeat
    # longer than half the timeout (the bus, or the launcher, was away).
    for i, _reason in reports:
        assert events[i][0] <= 500, (i, events)
    # A child whose own heartbeats come at most a timeout apart is never reported.
    own_gaps_ok = True
    t = last = 0
    for delay_ms, who, _status in events:
        t += delay_ms
        if who == 0:
            own_gaps_ok &= t - last <= 1000
            last = t
    if own_gaps_ok and t - last <= 1000:
        assert reports == []


# --- config and restart decision ------------------------------------------------------


def _cell(
    endpoint: str = "tcp/127.0.0.1:1", launcher: str = "", heartbeat_period_s: float = 0.1
) -> str:
    """The cell of these tests: a health monitor, restarted 0.2 s after it exits;
    ``launcher`` holds more lines of ``[launcher]``."""
    return cell_toml(
        "lh",
        endpoint,
        {"mon": 'kind = "health_monitor"'},
        heartbeat_period_s=heartbeat_period_s,
        launcher=f"{launcher}\n[launcher.restart]\nbackoff_initial_s = 0.2",
    )


def test_the_timeouts_have_documented_defaults(write_config: Callable[..., Path]) -> None:
    cell = load_cell_config(write_config(_cell()))
    assert cell.launcher.heartbeat_limit_s() == 20.0  # the period here is 0.1 s
    assert cell.launcher.start_timeout_s >= cell.launcher.heartbeat_limit_s()
    # Unset, the timeout follows a long period, so changing the period alone stays valid.
    slow = _cell(heartbeat_period_s=2.0)
    assert load_cell_config(write_config(slow)).launcher.heartbeat_limit_s() == 40.0


@pytest.mark.parametrize(
    ("launcher", "field", "words"),
    [
        ("heartbeat_timeout_s = 0.2", "launcher.heartbeat_timeout_s", "less than 3 heartbeat"),
        ("heartbeat_timeout_s = -1", "launcher.heartbeat_timeout_s", ">= 0"),
        ("start_timeout_s = 0.5", "launcher.start_timeout_s", "less than the heartbeat timeout"),
        ("start_timeout_s = -1", "launcher.start_timeout_s", ">= 0"),
    ],
)
def test_bad_timeouts_name_the_file_and_field(
    write_config: Callable[..., Path], launcher: str, field: str, words: str
) -> None:
    path = write_config(_cell(launcher=launcher))
    with pytest.raises(ConfigError) as err:
        load_cell_config(path)
    assert str(err.value).startswith(f"{path}:{field}: "), str(err.value)
    assert words in str(err.value)


def test_zero_timeouts_are_allowed(write_config: Callable[..., Path]) -> None:
    text = _cell(launcher="heartbeat_timeout_s = 0\nstart_timeout_s = 0")
    assert load_cell_config(write_config(text)).launcher.heartbeat_limit_s() == 0


def test_a_hung_child_is_restarted_even_if_it_exits_cleanly_on_sigterm() -> None:
    tracker = RestartTracker(RestartPolicy(policy="on-failure"))
    decision = tracker.on_exit(0, 12.0, hung="heartbeat lost for 5.0 s")
    assert decision.restart
    assert decision.reason.startswith("heartbeat lost for 5.0 s, stopped: exit code 0")
    never = RestartTracker(RestartPolicy(policy="never"))
    assert not never.on_exit(-9, 12.0, hung="heartbeat lost for 5.0 s").restart


# --- real processes --------------------------------------------------------------------


def _launcher_log(path: Path) -> list[dict[str, object]]:
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass  # a child's stray output
    return out


@pytest.mark.parametrize("secured", [False, True], ids=["open", "secured"])
def test_a_frozen_service_is_stopped_and_restarted_as_a_new_process(
    tmp_path: Path, port: int, write_config: Callable[..., Path], secured: bool
) -> None:
    endpoint = f"{'tls' if secured else 'tcp'}/127.0.0.1:{port}"
    text = _cell(endpoint, "heartbeat_timeout_s = 1.0\nstop_timeout_s = 1.0")
    if secured:
        text += "\n[security]\n"
    cfg = write_config(text)
    cell = load_cell_config(cfg)
    if secured:
        from tools.certs.cell import make_cell_certs

        make_cell_certs(cell, cell.certs_dir(), dt.datetime.now(dt.UTC))
    log_path = tmp_path / "launcher.log"
    with log_path.open("wb") as log_file:
        launcher = hricell(
            "launch", "--config", str(cfg), "--host", "a", "--no-warm-up",
            "--log-dir", str(tmp_path / "logs"), stderr=log_file,
        )  # fmt: skip
    frozen: int | None = None
    bus: ZenohBus | None = None
    try:
        from services.launcher import wait_for_endpoint

        assert wait_for_endpoint(endpoint, timeout_s=30), "the router never listened"
        bus = ZenohBus(cell.bus_for(cell.host("a")), "lh")
        pids: list[int] = []

        def on_beat(_k: str, hb: Heartbeat) -> None:
            if hb.service == "mon" and hb.pid not in pids:
                pids.append(hb.pid)

        bus.subscribe(bus.key("health/*"), Heartbeat, on_beat)
        wait_until(lambda: len(pids) >= 1, 30, "the monitor's first heartbeat")
        # The launcher's own session may link later than ours (TLS on a busy machine): a
        # service it never heard from is judged by the start timeout (120 s) instead.
        wait_until(
            lambda: any(
                "watching heartbeats" in str(r.get("msg", "")) for r in _launcher_log(log_path)
            ),
            30,
            "the launcher watching heartbeats",
        )
        time.sleep(0.5)  # a few of the monitor's heartbeats reach it
        frozen = pids[0]
        os.kill(frozen, signal.SIGSTOP)
        t0 = time.monotonic()
        # A bound for a loaded machine, not a figure: the launcher judges silence only
        # while the others' heartbeats keep arriving (the log says when it acted).
        wait_until(lambda: len(pids) >= 2, 90, "a new monitor process after the frozen one")
        print(f"frozen monitor replaced after {time.monotonic() - t0:.2f} s")
        assert pids[1] != frozen
        with pytest.raises(ProcessLookupError):
            os.kill(frozen, 0)  # gone (and reaped)
    finally:
        if bus is not None:
            bus.close()
        if frozen is not None:
            try:
                os.kill(frozen, signal.SIGCONT)  # never leave it frozen, whatever failed
            except ProcessLookupError:
                pass
        launcher.send_signal(signal.SIGINT)
        try:
            code = launcher.wait(timeout=30)
        except subprocess.TimeoutExpired:
            launcher.kill()
            raise
    assert code == 0
    messages = [str(r.get("msg", r.get("message", ""))) for r in _launcher_log(log_path)]
    lost = [m for m in messages if "heartbeat lost for" in m and m.startswith("mon")]
    assert lost, "\n".join(messages)
    assert any("stopping it (hang 1)" in m for m in lost), lost


def test_without_the_operator_certificate_a_secured_launch_supervises_processes_only(
    tmp_path: Path, port: int, write_config: Callable[..., Path]
) -> None:
    text = _cell(f"tls/127.0.0.1:{port}") + "\n[security]\n"
    cfg = write_config(text)
    cell = load_cell_config(cfg)
    from tools.certs.cell import make_cell_certs

    make_cell_certs(cell, cell.certs_dir(), dt.datetime.now(dt.UTC))
    for suffix in (".pem", ".key"):
        (cell.certs_dir() / f"operator{suffix}").unlink()
    launcher = Launcher(cell, [cell.host("a")], logging.getLogger("test.launcher"))
    records: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    handler = Keep()
    launcher.log.addHandler(handler)
    try:
        launcher.start()
        wait_until(
            lambda: any("cannot join the secured bus" in r.getMessage() for r in records),
            10,
            "the launcher's one line about process-only supervision",
        )
        launcher.poll()
        assert set(launcher.pids()) == {"router_a", "mon"}  # it launched all the same
    finally:
        launcher.stop()
        launcher.log.removeHandler(handler)
    lines = [r.getMessage() for r in records if "hung services are not detected" in r.getMessage()]
    assert len(lines) == 1, lines


def test_stop_lets_a_stopped_child_handle_its_sigterm(
    tmp_path: Path, port: int, write_config: Callable[..., Path]
) -> None:
    cfg = write_config(_cell(f"tcp/127.0.0.1:{port}"))
    cell = load_cell_config(cfg)
    launcher = Launcher(cell, [cell.host("a")], logging.getLogger("test.launcher"))
    try:
        launcher.start()
        mon = launcher.pids()["mon"]
        # Up far enough to have its handlers: its first heartbeat is on the bus.
        bus = ZenohBus(cell.bus_for(cell.host("a")), "lh")
        try:
            seen: list[int] = []
            bus.subscribe(bus.key("health/mon"), Heartbeat, lambda _k, hb: seen.append(hb.pid))
            wait_until(lambda: mon in seen, 30, "the monitor's first heartbeat")
        finally:
            bus.close()
        os.kill(mon, signal.SIGSTOP)
    finally:
        launcher.stop(grace_s=10.0)
    (child,) = [c for c in launcher.children if c.instance == "mon"]
    # SIGTERM alone would wait for a SIGCONT that never comes, and end in SIGKILL (-9).
    assert child.exits == [0]
