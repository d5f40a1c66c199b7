"""hricell's bus: typed messages over eclipse-zenoh, plus the foundation every layer uses.

``bus`` is the bottom layer: messages, the key scheme, the codec, the zenoh and
in-memory buses, errors and typed config loading. It imports nothing else of
hricell.
"""

from __future__ import annotations

from bus.base_bus import BaseBus, RawSample, Subscription
from bus.calibration_file import read_calibration, write_calibration
from bus.codec import (
    Codec,
    all_json_schemas,
    encoding_for,
    json_encoding_for,
    json_schema,
    message_encoding_of,
    schema_of_encoding,
)
from bus.config import DEFAULT_ROUTER_ENDPOINT, BusConfig, TlsConfig
from bus.configfile import StrictConfig, convert_config, load_toml, read_toml
from bus.errors import (
    BusError,
    CalibrationError,
    ConfigError,
    DecodeError,
    HricellError,
    RecordingError,
)
from bus.keys import PREFIX, STREAMS, StreamSpec, cell_prefix, stream_key, stream_of, validate_name
from bus.memory_bus import InMemoryBus
from bus.rejects import RejectCounter
from bus.zenoh_bus import ZenohBus, zenoh_config

__all__ = [
    "DEFAULT_ROUTER_ENDPOINT",
    "PREFIX",
    "STREAMS",
    "BaseBus",
    "BusConfig",
    "BusError",
    "CalibrationError",
    "Codec",
    "ConfigError",
    "DecodeError",
    "HricellError",
    "InMemoryBus",
    "RawSample",
    "RecordingError",
    "RejectCounter",
    "StreamSpec",
    "StrictConfig",
    "Subscription",
    "TlsConfig",
    "ZenohBus",
    "all_json_schemas",
    "cell_prefix",
    "convert_config",
    "encoding_for",
    "json_encoding_for",
    "json_schema",
    "load_toml",
    "message_encoding_of",
    "read_calibration",
    "read_toml",
    "schema_of_encoding",
    "stream_key",
    "stream_of",
    "validate_name",
    "write_calibration",
    "zenoh_config",
]
