"""Wire codec (msgpack) and the JSON forms used for recordings and schemas.

``decode`` raises exactly one error type, :class:`DecodeError`, naming the key,
the message type and the field that failed.
"""

from __future__ import annotations

import base64
import re
from collections.abc import Callable
from typing import Any, TypeVar

import msgspec

from protocol.arrays import NDArray
from protocol.messages import MESSAGE_TYPES, Message

T = TypeVar("T", bound=Message)

_encoder = msgspec.msgpack.Encoder()
_decoders: dict[type, msgspec.msgpack.Decoder] = {}
_json_encoder = msgspec.json.Encoder()


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type."""

    def __init__(self, key: str, type_name: str, field: str, reason: str) -> None:
        self.key, self.type_name, self.field, self.reason = key, type_name, field, reason
        where = f" field {field}" if field else ""
        super().__init__(f"{key}: bad {type_name}{where}: {reason}")


_PATH = re.compile(r"\s*- at `\$(?P<path>[^`]*)`\s*$")


def _split_error(err: Exception) -> tuple[str, str]:
    """msgspec says 'reason - at `$.a.b`': split into field path and reason."""
    text = str(err)
    match = _PATH.search(text)
    if not match:
        return "", text
    return match.group("path").lstrip(".") or "", text[: match.start()].strip()


def encode(msg: Message) -> bytes:
    """Message to msgpack bytes."""
    return _encoder.encode(msg)


def encoder() -> msgspec.msgpack.Encoder:
    """The wire encoder itself (``encode`` and ``encode_into`` without a wrapper's call)."""
    return _encoder


def encode_into(msg: Message, buffer: bytearray) -> None:
    """Message to msgpack in ``buffer`` (resized to fit; its allocation is kept for reuse)."""
    _encoder.encode_into(msg, buffer)


# What msgspec raises for a payload that is not a valid message (ValidationError is a
# DecodeError); _decode_error says which.
_DECODE_FAILURES = (msgspec.DecodeError, ValueError, TypeError, OverflowError)


def _msgspec_decoder(cls: type[T]) -> msgspec.msgpack.Decoder:
    dec = _decoders.get(cls)
    if dec is None:
        dec = _decoders[cls] = msgspec.msgpack.Decoder(cls)
    return dec


def _decode_error(err: Exception, cls: type, key: str) -> DecodeError:
    if isinstance(err, msgspec.ValidationError):
        field, reason = _split_error(err)
        return DecodeError(key, cls.__name__, field, reason)
    return DecodeError(key, cls.__name__, "", f"not a msgpack message ({err})")


def decode(payload: bytes | bytearray | memoryview, cls: type[T], key: str = "") -> T:
    """msgpack bytes to a validated message; raises DecodeError.

    Binary fields of the result are views into ``payload`` (no copy), so anything but
    immutable ``bytes`` is copied first: a view into a buffer its owner later reuses
    would silently change under the message.
    """
    if type(payload) is not bytes:
        payload = bytes(payload)
    try:
        return _msgspec_decoder(cls).decode(payload)
    except _DECODE_FAILURES as err:
        raise _decode_error(err, cls, key) from None


def decoder(cls: type[T], key: str = "") -> Callable[[bytes], T]:
    """``decode`` for one type and key, made once: immutable ``bytes`` in (see ``decode``),
    the message out or DecodeError (for a subscriber's per-message path)."""
    raw = _msgspec_decoder(cls).decode

    def decode_bytes(payload: bytes) -> T:
        try:
            return raw(payload)
        except _DECODE_FAILURES as err:
            raise _decode_error(err, cls, key) from None

    return decode_bytes


def message_type(name: str) -> type[Message]:
    """Look a message type up by name; the error lists the known ones."""
    try:
        return MESSAGE_TYPES[name]
    except KeyError:
        raise ValueError(
            f"unknown message type {name!r}; known types: {', '.join(sorted(MESSAGE_TYPES))}"
        ) from None


# ----------------------------------------------------------------------------- JSON forms
#
# In JSON (recordings, `lfd echo`, `lfd pub`) an NDArray is shown as
# {"shape": [...], "dtype": "<f8", "values": [...]} so people can read the numbers;
# image bytes stay base64 as foxglove.RawImage expects.

def _arrays_to_values(obj: Any) -> Any:
    if isinstance(obj, dict):
        if obj.keys() == {"data", "shape", "dtype"} and isinstance(obj["data"], str):
            arr = NDArray(base64.b64decode(obj["data"]), obj["shape"], obj["dtype"]).numpy()
            return {"shape": obj["shape"], "dtype": obj["dtype"], "values": arr.ravel().tolist()}
        return {k: _arrays_to_values(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_arrays_to_values(v) for v in obj]
    return obj


def _values_to_arrays(obj: Any) -> Any:
    if isinstance(obj, dict):
        if "values" in obj and "dtype" in obj and "shape" in obj and len(obj) == 3:
            import numpy as np

            arr = np.asarray(obj["values"], dtype=np.dtype(obj["dtype"])).reshape(obj["shape"])
            return NDArray.of(arr)
        return {k: _values_to_arrays(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_values_to_arrays(v) for v in obj]
    return obj


def to_json_obj(msg: Message) -> dict[str, Any]:
    """A message as plain JSON-able data (arrays as value lists, bytes as base64)."""
    return _arrays_to_values(msgspec.to_builtins(msg))


def to_json(msg: Message) -> bytes:
    return _json_encoder.encode(to_json_obj(msg))


def from_json_obj(obj: Any, cls: type[T], key: str = "") -> T:
    """Plain data (as made by ``to_json_obj`` or typed by a person) to a validated message."""
    try:
        return msgspec.convert(_values_to_arrays(obj), cls, from_attributes=True)
    except msgspec.ValidationError as err:
        field, reason = _split_error(err)
        raise DecodeError(key, cls.__name__, field, reason) from None
    except (ValueError, TypeError) as err:
        raise DecodeError(key, cls.__name__, "", str(err)) from None


def from_json(data: bytes | str, cls: type[T], key: str = "") -> T:
    try:
        obj = msgspec.json.decode(data)
    except msgspec.DecodeError as err:
        raise DecodeError(key, cls.__name__, "", f"invalid JSON ({err})") from None
    return from_json_obj(obj, cls, key)


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """JSON schema of the JSON form of ``cls`` (NDArray shown as value lists)."""
    schema = msgspec.json.schema(cls)
    defs = schema.get("$defs", {})
    if "NDArray" in defs:
        defs["NDArray"] = {
            "title": "NDArray",
            "type": "object",
            "description": "numeric array: shape, numpy dtype, values in row-major order",
            "properties": {
                "shape": {"type": "array", "items": {"type": "integer"}},
                "dtype": {"type": "string"},
                "values": {"type": "array", "items": {"type": "number"}},
            },
            "required": ["shape", "dtype", "values"],
        }
    schema["title"] = cls.__name__
    schema["x-schema-version"] = cls.SCHEMA_VERSION
    return schema
