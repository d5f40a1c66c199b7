"""Event handler node: ``commands/<sender>`` in, ``robot/command`` and
``commands/<sender>/result`` out; ``robot/result`` and the joint states back in.

Commands arrive undecoded so that a payload that does not decode still gets an
answer: it is counted in the bus's reject counters (the heartbeat carries them)
and the sender hears ``rejected`` with the decoder's reason (with the request id,
when the payload has a readable one).
"""

from __future__ import annotations

import time

import msgspec

from bus import BaseBus, RawSample
from bus.codec import schema_of_encoding
from bus.keys import validate_name
from bus.messages import CommandResult, Heartbeat, JointState, Message, RobotCommand
from kinematics import load_robot_config
from services.event_handler.core import EventHandlerCore, Output
from services.event_handler.settings import EventHandlerSettings
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["EventHandlerNode"]


class EventHandlerNode(Node):
    """Runs :class:`EventHandlerCore` on the bus."""

    #: How often it checks that the software robot is still heard (s).
    tick_period_s = 0.5

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: EventHandlerSettings = ctx.settings
        self.core = EventHandlerCore(
            self.settings, load_robot_config(ctx.resolve(self.settings.robot))
        )
        self._commands = bus.key("commands/*")
        self._prefix = bus.key("commands/")
        self._results = bus.key("robot/result")
        self._joints = bus.key(self.settings.joint_state_stream)
        self._robot_health = bus.key(f"health/{self.settings.robot_instance}")
        self._keys: dict[str, str] = {}

    def raw_inputs(self) -> tuple[str, ...]:
        return (self._commands,)

    def inputs(self) -> dict[str, type[Message]]:
        return {
            self._results: CommandResult,
            self._joints: JointState,
            self._robot_health: Heartbeat,
        }

    def on_raw(self, sample: RawSample) -> Outputs:
        now = time.time_ns()
        # A put on a wildcard key (hricell/<cell>/*/x) reaches commands/* too, under its
        # own key: only what follows commands/ names a sender, and a key outside it is
        # no sender's.
        sender = sample.key.removeprefix(self._prefix)
        try:
            # Its reply goes to commands/<sender>/result: a sender that is not one plain
            # key chunk ('', '*', '**', 'a/b', a key outside commands/) has no key to
            # answer on, and an answer on a wildcard would reach every application.
            validate_name("sender", sender)
        except ValueError as exc:
            self.bus.rejects.reject(sample.key, f"{RobotCommand.SCHEMA}: {exc}")
            return ()
        schema = schema_of_encoding(sample.encoding)
        try:
            if schema and schema != RobotCommand.SCHEMA:
                raise ValueError(f"schema {schema!r}, expected {RobotCommand.SCHEMA!r}")
            cmd = self.bus.codec.decode(sample.payload, RobotCommand)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as exc:
            self.bus.rejects.reject(sample.key, f"{RobotCommand.SCHEMA}: {exc}")
            return self._out(
                self.core.on_malformed(sender, _request_id(sample.payload), str(exc), now)
            )
        return self._out(self.core.on_command(sender, cmd, now))

    def on_message(self, key: str, msg: Message) -> Outputs:
        if isinstance(msg, JointState):
            self.core.on_joint_state(msg)
            return ()
        if isinstance(msg, Heartbeat):
            return self._out(self.core.on_robot_heartbeat(msg.pid, time.time_ns()))
        assert isinstance(msg, CommandResult)
        return self._out(self.core.on_robot_result(msg, time.time_ns()))

    def on_tick(self, now_ns: int) -> Outputs:
        return self._out(self.core.on_tick(now_ns))

    def _out(self, outputs: list[Output]) -> Outputs:
        res = []
        for stream, msg in outputs:
            key = self._keys.get(stream)
            if key is None:
                key = self._keys[stream] = self.bus.key(stream)
            res.append((key, msg))
        return res

    def status(self) -> tuple[str, str]:
        return self.core.status()


def _request_id(payload: bytes) -> str:
    """The request id of a payload that did not decode, if it has a readable one."""
    try:
        return _REQUEST_ID.decode(payload).request_id
    except (msgspec.DecodeError, msgspec.ValidationError, RecursionError):
        return ""  # not JSON, no string request_id, or nested too deep to read


class _RequestId(msgspec.Struct):
    request_id: str = ""


#: Reads only ``request_id`` (the stdlib's ``json.loads`` recursed into anything).
_REQUEST_ID = msgspec.json.Decoder(_RequestId)
