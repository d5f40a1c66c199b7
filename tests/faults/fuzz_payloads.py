"""Bad payloads made from the real message schemas, as hypothesis strategies.

A valid message is encoded to its JSON tree; the tree is walked together with the
message type's msgspec type information, so every mutation knows what the field at
its site accepts and can break exactly that: a required field dropped, a value of a
type the field does not take, NaN/inf tokens, numbers far out of range or across a
declared bound, a fixed-length or length-coupled array one too long or short, an
unknown schema version, the bytes cut short or structurally broken, random bytes,
and a payload of another schema. Structural JSON: arrays and objects nested 200,000
deep (the whole payload, or one field's value) or 1,000 deep in a field, integers of
thousands of digits, floats of 1e308 where an integer is expected, ``-0``, and a field
given twice (a valid and an invalid value, in either order). Every mutation is meant to
be invalid: a correct subscriber drops it (only ``huge`` numbers on fields without a
declared range, integers of a thousand digits, ``-0`` and nesting inside a field the
schema does not have may decode, and then the receiving core has to cope with them).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgspec
import msgspec.inspect as mi
from hypothesis import strategies as st

from bus.codec import Codec, encoding_for, json_encoding_for
from bus.messages import ALL_MESSAGES, Message, RawImage
from bus.raw_image_protobuf import _varint

__all__ = ["KINDS", "MUST_REJECT", "STRUCTURAL", "Payload", "Site", "bad_payloads", "sites"]

#: Every mutation kind, in the order reports list them.
KINDS = (
    "missing_field",
    "wrong_type",
    "nan_inf",
    "huge",
    "out_of_range",
    "wrong_length",
    "wrong_version",
    "truncated",
    "malformed",
    "random_bytes",
    "wrong_schema",
    "deep_nesting",
    "deep_extra",
    "long_integer",
    "float_for_int",
    "negative_zero",
    "duplicate_key",
)
#: The structural JSON kinds (listed apart in the fuzz report).
STRUCTURAL = KINDS[KINDS.index("deep_nesting") :]
#: Kinds no schema can accept: a typed subscriber must reject every one. Huge numbers
#: on fields without a declared range, and arrays one joint too long or short (the
#: schema does not know the robot), decode: the service receiving them has to cope.
#: So do ``-0`` (0, or -0.0 in a float); an integer of up to 4,300 digits in an integer
#: field (msgspec hands it to Python's ``int``, which refuses more; a float field refuses
#: anything past 1.8e308); and a field the schema does not have nested 1,000 deep
#: (msgspec skips unknown fields, but recursively, and refuses the payload only when the
#: skip reaches the interpreter's recursion limit, 1,000 frames counted from wherever
#: the receiving thread's stack already is).
MUST_REJECT = frozenset(KINDS) - {
    "huge",
    "wrong_length",
    "negative_zero",
    "deep_extra",
    "long_integer",
}

_NAN_INF = ("NaN", "nan", "Infinity", "-Infinity", "inf", "1e999", "-1e999", "1E400")
_CODEC = Codec()
_HUGE_FLOATS = (1e300, -1e300, 1.7976931348623157e308, -1e30, 1e12)
_HUGE_INTS = (2**63, 2**64, 2**64 + 1, 2**80, 10**30, -(2**63) - 1)
#: How deep the nesting kinds go: far past any recursion limit, and a moderate depth
#: that a parser without a limit of its own handles but that no schema takes.
_DEEP, _MODERATE = 200_000, 1_000
#: Integers of thousands of digits (Python's ``int()`` refuses more than 4,300).
_LONG_DIGITS = (1_000, 4_301, 20_000)
#: Floats where an integer is expected: 1e308-scale, beyond int64, and integral ones.
_FLOATS_FOR_INT = ("1e308", "-1e308", "1.7976931348623157e308", "9.3e18", "1.0", "-0.0", "1E2")
_NEGATIVE_ZEROS_INT = ("-0",)
_NEGATIVE_ZEROS_FLOAT = ("-0", "-0.0", "-0e0", "-0.0E-5", "-1e-400")
_JSON_KINDS: dict[str, Any] = {
    "int": 7,
    "float": 2.5,
    "str": "x",
    "bool": True,
    "null": None,
    "array": [1, 2],
    "object": {"a": 1},
}


@dataclass(frozen=True)
class Payload:
    """One payload to publish.

    Attributes:
        kind: Mutation kind (one of :data:`KINDS`).
        site: Where in the message it was applied (``$.people[0].joints[3].position_m``).
        data: The bytes.
        encoding: The zenoh encoding to publish with.
    """

    kind: str
    site: str
    data: bytes
    encoding: str


@dataclass(frozen=True)
class Site:
    """A place in a message's JSON tree and the type information that governs it."""

    path: tuple[str | int, ...]
    info: Any
    value: Any

    @property
    def name(self) -> str:
        out = "$"
        for p in self.path:
            out += f"[{p}]" if isinstance(p, int) else f".{p}"
        return out


def _accepted(info: Any) -> set[str]:
    """JSON value kinds a field of type ``info`` can decode from."""
    if isinstance(info, mi.IntType):
        return {"int"}
    if isinstance(info, mi.FloatType):
        return {"int", "float"}
    if isinstance(info, mi.StrType | mi.BytesType):
        return {"str"}
    if isinstance(info, mi.LiteralType):
        return {"str" if isinstance(v, str) else "int" for v in info.values}
    if isinstance(info, mi.BoolType):
        return {"bool"}
    if isinstance(info, mi.NoneType):
        return {"null"}
    if isinstance(info, mi.StructType | mi.DictType):
        return {"object"}
    if isinstance(info, mi.TupleType | mi.VarTupleType | mi.ListType):
        return {"array"}
    if isinstance(info, mi.UnionType):
        return set().union(*(_accepted(t) for t in info.types))
    return set(_JSON_KINDS)  # Any: takes everything


def _member(info: Any, value: Any) -> Any:
    """The member of a union that ``value`` decoded as."""
    if not isinstance(info, mi.UnionType):
        return info
    kind = _kind_of(value)
    for t in info.types:
        if kind in _accepted(t):
            return t
    return info


def _kind_of(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "str"
    if isinstance(value, list):
        return "array"
    return "object"


def sites(info: Any, value: Any, path: tuple[str | int, ...] = ()) -> list[Site]:
    """Every site of ``value`` (a JSON tree) decoded as type ``info``, depth first."""
    out = [Site(path, info, value)]
    info = _member(info, value)
    if isinstance(info, mi.StructType) and isinstance(value, dict):
        for f in info.fields:
            if f.encode_name in value:
                out += sites(f.type, value[f.encode_name], (*path, f.encode_name))
    elif isinstance(info, mi.TupleType) and isinstance(value, list):
        for i, (t, v) in enumerate(zip(info.item_types, value, strict=False)):
            out += sites(t, v, (*path, i))
    elif isinstance(info, mi.VarTupleType | mi.ListType) and isinstance(value, list):
        for i, v in enumerate(value):
            out += sites(info.item_type, v, (*path, i))
    elif isinstance(info, mi.DictType) and isinstance(value, dict):
        for k, v in value.items():
            out += sites(info.value_type, v, (*path, k))
    return out


def _get(tree: Any, path: tuple[str | int, ...]) -> Any:
    for p in path:
        tree = tree[p]
    return tree


def _set(tree: Any, path: tuple[str | int, ...], value: Any) -> Any:
    """A copy of ``tree`` with the value at ``path`` replaced (the root if empty)."""
    if not path:
        return value
    tree = json.loads(json.dumps(tree))
    parent = _get(tree, path[:-1])
    parent[path[-1]] = value
    return tree


_TOKEN = "\u0000tok\u0000"


def _encode(tree: Any, token: str | None = None) -> bytes:
    """JSON bytes of ``tree``; a string equal to the token marker becomes ``token`` raw."""
    data = json.dumps(tree, separators=(",", ":")).encode()
    if token is not None:
        data = data.replace(json.dumps(_TOKEN).encode(), token.encode())
    return data


def _numeric(s: Site) -> bool:
    return isinstance(s.info, mi.IntType | mi.FloatType) and _kind_of(s.value) in {"int", "float"}


def _bounded(s: Site) -> bool:
    i = s.info
    if isinstance(i, mi.IntType | mi.FloatType):
        return any(b is not None for b in (i.gt, i.ge, i.lt, i.le))
    return isinstance(i, mi.LiteralType) and s.path[-1:] != ("schema_version",)


def _beyond(info: Any) -> list[Any]:
    """Values just across ``info``'s declared bounds (or outside a literal's values)."""
    if isinstance(info, mi.LiteralType):
        return ["not-a-value", 12345] if any(isinstance(v, str) for v in info.values) else [-7]
    out: list[Any] = []
    step = 1 if isinstance(info, mi.IntType) else 1e-6
    if info.ge is not None:
        out.append(info.ge - step)
    if info.gt is not None:
        out.append(info.gt)
    if info.le is not None:
        out.append(info.le + (step if isinstance(info, mi.IntType) else max(1e-6, abs(info.le))))
    if info.lt is not None:
        out.append(info.lt)
    return out


def _resizable(s: Site) -> bool:
    """Arrays whose length is fixed by their type or tied to a sibling's: lengths of
    leaves (numbers, names). Arrays of structs (people, parts) may be any length."""
    if isinstance(s.info, mi.TupleType):
        return True
    if isinstance(s.info, mi.VarTupleType) and isinstance(s.value, list) and s.value:
        item = s.info.item_type
        return isinstance(item, mi.IntType | mi.FloatType | mi.StrType | mi.TupleType)
    return False


def _outside_strings(data: bytes) -> tuple[list[int], list[int]]:
    """Offsets of ``data`` (JSON) outside strings: where a byte can go in (before the
    byte there), and which bytes are not string content (quotes included)."""
    gaps, bytes_, inside, escaped = [], [], False, False
    for i, b in enumerate(data):
        if inside:
            if escaped:
                escaped = False
            elif b == 0x5C:  # backslash
                escaped = True
            elif b == 0x22:
                inside = False
                bytes_.append(i)
            continue
        gaps.append(i)
        bytes_.append(i)
        inside = b == 0x22
    return [*gaps, len(data)], bytes_


def _nested(depth: int, kind: str) -> str:
    """JSON nested ``depth`` deep: arrays, or objects keyed ``""``."""
    if kind == "array":
        return "[" * depth + "]" * depth
    return '{"":' * depth + "0" + "}" * depth


def _is_int(s: Site) -> bool:
    return isinstance(s.info, mi.IntType) and _kind_of(s.value) == "int"


def _object_text(members: list[tuple[str, str]]) -> str:
    """A JSON object of raw ``(key, value text)`` members, repeated keys kept."""
    return "{" + ",".join(f"{json.dumps(k)}:{v}" for k, v in members) + "}"


_PROTOBUF_KINDS = ("truncated", "random_bytes", "wrong_version")


def _protobuf_payload(draw: st.DrawFn, msg: Message, kind: str) -> Payload:
    """A bad protobuf payload of ``msg`` (every field is written, and the last ones are
    checked, so any cut is invalid)."""
    enc = encoding_for(type(msg))
    valid = _CODEC.encode(msg)
    if kind == "truncated":
        cut = draw(st.integers(0, len(valid) - 1))
        return Payload(kind, f"protobuf byte {cut}", valid[:cut], enc)
    if kind == "random_bytes":
        return Payload(kind, "protobuf", draw(st.binary(max_size=64)), enc)
    # Foxglove's messages carry no version; a raw image of hricell 0.x carried it as
    # field 17, which is still read and checked.
    version = draw(st.sampled_from([0, 2, 3, 99, 2**32]))
    bad = valid + b"\x88\x01" + _varint(version)
    return Payload(kind, "protobuf field 17 (schema_version)", bad, enc)


@st.composite
def bad_payloads(
    draw: st.DrawFn,
    msg: Message,
    kinds: tuple[str, ...] = KINDS,
) -> Payload:
    """One bad payload made from the valid message ``msg``."""
    msg_type = type(msg)
    # The tree's mutations go out as JSON, which every type decodes from; a type that
    # travels as protobuf (raw images) also gets its own bytes cut and replaced.
    enc = json_encoding_for(msg_type)
    tree = json.loads(msgspec.json.encode(msg))  # lists, not the tuples to_builtins gives
    valid = _encode(tree)
    everything = sites(mi.type_info(msg_type), tree)
    kind = draw(st.sampled_from(kinds))
    protobuf_kinds = _PROTOBUF_KINDS if msg_type is RawImage else _PROTOBUF_KINDS[:2]
    if encoding_for(msg_type) != enc and kind in protobuf_kinds and draw(st.booleans()):
        return _protobuf_payload(draw, msg, kind)

    def pick(pred: Callable[[Site], bool]) -> Site | None:
        cands = [s for s in everything if pred(s)]
        return draw(st.sampled_from(cands)) if cands else None

    def fallback() -> Payload:
        cut = draw(st.integers(0, len(valid) - 1))
        return Payload("truncated", f"byte {cut}", valid[:cut], enc)

    if kind == "missing_field":
        s = pick(
            lambda s: (
                isinstance(s.info, mi.StructType)
                and any(f.required and f.encode_name in s.value for f in s.info.fields)
            )
        )
        if s is None:
            return fallback()
        name = draw(
            st.sampled_from(
                [f.encode_name for f in s.info.fields if f.required and f.encode_name in s.value]
            )
        )
        value = {k: v for k, v in s.value.items() if k != name}
        return Payload(kind, f"{s.name}.{name}", _encode(_set(tree, s.path, value)), enc)
    if kind == "wrong_type":
        s = pick(lambda s: s.path != () and _accepted(s.info) != set(_JSON_KINDS))
        if s is None:
            return fallback()
        wrong = draw(st.sampled_from(sorted(set(_JSON_KINDS) - _accepted(s.info))))
        return Payload(kind, s.name, _encode(_set(tree, s.path, _JSON_KINDS[wrong])), enc)
    if kind == "nan_inf":
        s = pick(_numeric)
        if s is None:
            return fallback()
        tok = draw(st.sampled_from(_NAN_INF))
        return Payload(kind, s.name, _encode(_set(tree, s.path, _TOKEN), tok), enc)
    if kind == "huge":
        s = pick(_numeric)
        if s is None:
            return fallback()
        pool = _HUGE_INTS if isinstance(s.info, mi.IntType) else _HUGE_FLOATS + _HUGE_INTS[:2]
        value = draw(st.sampled_from(pool))
        return Payload(kind, s.name, _encode(_set(tree, s.path, value)), enc)
    if kind == "out_of_range":
        s = pick(_bounded)
        if s is None:
            return fallback()
        value = draw(st.sampled_from(_beyond(s.info)))
        return Payload(kind, s.name, _encode(_set(tree, s.path, value)), enc)
    if kind == "wrong_length":
        s = pick(_resizable)
        if s is None:
            return fallback()
        grow = not s.value or draw(st.booleans())
        value = [*s.value, s.value[-1] if s.value else 0.0] if grow else s.value[:-1]
        return Payload(kind, s.name, _encode(_set(tree, s.path, value)), enc)
    if kind == "wrong_version":
        version = draw(st.sampled_from([0, 2, 3, 99, -1, 2**32]))
        return Payload(kind, "$.schema_version", _encode({**tree, "schema_version": version}), enc)
    if kind == "truncated":
        return fallback()
    if kind == "malformed":
        # Only outside strings: inside one, a stray byte makes another (valid) string.
        gaps, outside = _outside_strings(valid)
        if draw(st.booleans()):
            i = draw(st.sampled_from([i for i in outside if valid[i] in b'{}[]:,"']))
            return Payload(kind, f"byte {i} deleted", valid[:i] + valid[i + 1 :], enc)
        i = draw(st.sampled_from(gaps))
        junk = draw(st.sampled_from([b"\x00", b"\xff", b"\xc3\x28", b"{", b"[", b'"', b"}}"]))
        return Payload(kind, f"byte {i} inserted", valid[:i] + junk + valid[i:], enc)
    if kind == "random_bytes":
        data = draw(
            st.one_of(
                st.binary(max_size=64),
                st.sampled_from([b"", b"null", b"[]", b"{}", b"0", b'"x"', b"true", b"[{}]"]),
            )
        )
        return Payload(kind, "", data, enc)
    if kind == "deep_nesting":
        shape = draw(st.sampled_from(["array", "object"]))
        s = pick(lambda s: s.path != ())
        where = draw(st.sampled_from(["whole", "field", "moderate", "extra"]))
        if where == "whole" or s is None:
            return Payload(kind, f"$ {shape} {_DEEP} deep", _nested(_DEEP, shape).encode(), enc)
        if where == "extra":  # a field the schema does not have: skipped, recursively
            data = valid[:-1] + b',"fuzz_extra":' + _nested(_DEEP, shape).encode() + b"}"
            return Payload(kind, f"$.fuzz_extra {shape} {_DEEP} deep", data, enc)
        depth = _DEEP if where == "field" else _MODERATE
        data = _encode(_set(tree, s.path, _TOKEN), _nested(depth, shape))
        return Payload(kind, f"{s.name} {shape} {depth} deep", data, enc)
    if kind == "deep_extra":
        shape = draw(st.sampled_from(["array", "object"]))
        data = valid[:-1] + b',"fuzz_extra":' + _nested(_MODERATE, shape).encode() + b"}"
        return Payload(kind, f"$.fuzz_extra {shape} {_MODERATE} deep", data, enc)
    if kind == "long_integer":
        s = pick(_numeric)
        if s is None:
            return fallback()
        digits = draw(st.sampled_from(_LONG_DIGITS))
        tok = draw(st.sampled_from(["", "-"])) + "9" * digits
        data = _encode(_set(tree, s.path, _TOKEN), tok)
        return Payload(kind, f"{s.name} {len(tok)} chars", data, enc)
    if kind == "float_for_int":
        s = pick(_is_int)
        if s is None:
            return fallback()
        tok = draw(st.sampled_from(_FLOATS_FOR_INT))
        return Payload(kind, f"{s.name} = {tok}", _encode(_set(tree, s.path, _TOKEN), tok), enc)
    if kind == "negative_zero":
        s = pick(_numeric)
        if s is None:
            return fallback()
        pool = _NEGATIVE_ZEROS_INT if isinstance(s.info, mi.IntType) else _NEGATIVE_ZEROS_FLOAT
        tok = draw(st.sampled_from(pool))
        return Payload(kind, f"{s.name} = {tok}", _encode(_set(tree, s.path, _TOKEN), tok), enc)
    if kind == "duplicate_key":
        # A field of an object given twice, its valid value and one of a type it does
        # not take, in either order: a parser that keeps the first or the last would
        # see a valid message.
        s = pick(
            lambda s: (
                len(s.path) > 0
                and isinstance(s.path[-1], str)
                and _accepted(s.info) != set(_JSON_KINDS)
            )
        )
        if s is None:
            return fallback()
        name = s.path[-1]
        assert isinstance(name, str)
        parent = _get(tree, s.path[:-1])
        wrong = draw(st.sampled_from(sorted(set(_JSON_KINDS) - _accepted(s.info))))
        bad_value = json.dumps(_JSON_KINDS[wrong])
        first_valid = draw(st.booleans())
        members: list[tuple[str, str]] = []
        for k, v in parent.items():
            if k != name:
                members.append((k, json.dumps(v, separators=(",", ":"))))
                continue
            good = (k, json.dumps(v, separators=(",", ":")))
            members += [good, (k, bad_value)] if first_valid else [(k, bad_value), good]
        order = f"valid then {wrong}" if first_valid else f"{wrong} then valid"
        data = _encode(_set(tree, s.path[:-1], _TOKEN), _object_text(members))
        return Payload(kind, f"{s.name} twice: {order}", data, enc)
    assert kind == "wrong_schema"
    other = draw(st.sampled_from(sorted(set(ALL_MESSAGES) - {msg_type.SCHEMA})))
    tag = draw(st.sampled_from(["mismatch", "untagged", "tag-only"]))
    if tag == "mismatch":  # the right bytes, another schema's tag
        return Payload(kind, other, valid, f"application/json;{other}")
    # Another schema's shape: untagged, or tagged as the expected schema.
    shape = _encode({"stamp_ns": tree["stamp_ns"], "x": {"y": [1, 2]}, "schema": other})
    return Payload(kind, other, shape, "application/json" if tag == "untagged" else enc)
