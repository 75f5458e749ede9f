"""Numeric arrays on the wire: little-endian bytes plus shape and dtype."""

from __future__ import annotations

from typing import Any

import msgspec
import numpy as np

# The dtypes allowed on the wire (little-endian numpy type strings).
ALLOWED_DTYPES = frozenset({"<f8", "<f4", "<i8", "<i4", "<i2", "|i1", "|u1", "<u2", "<u4", "|b1"})
# Refuse arrays larger than this many bytes: a hostile payload must not exhaust memory.
MAX_ARRAY_BYTES = 64 * 1024 * 1024


class NDArray(msgspec.Struct, frozen=True):
    """A numeric array: raw little-endian bytes, shape and numpy dtype string."""

    data: bytes
    shape: list[int]
    dtype: str

    def __post_init__(self) -> None:
        if self.dtype not in ALLOWED_DTYPES:
            raise ValueError(f"dtype {self.dtype!r} is not allowed (allowed: {sorted(ALLOWED_DTYPES)})")
        if any(n < 0 for n in self.shape):
            raise ValueError(f"negative dimension in shape {self.shape}")
        if len(self.data) > MAX_ARRAY_BYTES:
            raise ValueError(f"array of {len(self.data)} bytes exceeds {MAX_ARRAY_BYTES}")
        expected = int(np.prod(self.shape, dtype=np.int64)) * np.dtype(self.dtype).itemsize
        if expected != len(self.data):
            raise ValueError(f"shape {self.shape} of {self.dtype} needs {expected} bytes, got {len(self.data)}")

    @classmethod
    def of(cls, array: Any, dtype: str | None = None) -> NDArray:
        """Wrap a numpy array (or anything array-like); ``dtype`` forces a wire type."""
        a = np.asarray(array)
        if dtype is not None:
            a = a.astype(np.dtype(dtype), copy=False)
        a = np.ascontiguousarray(a.astype(a.dtype.newbyteorder("<"), copy=False))
        return cls(data=a.tobytes(), shape=list(a.shape), dtype=a.dtype.str)

    def numpy(self) -> np.ndarray:
        """A read-only numpy view of the bytes."""
        return np.frombuffer(self.data, dtype=np.dtype(self.dtype)).reshape(self.shape)

    def expect(self, shape: tuple[int | None, ...], *, finite: bool = False, name: str = "array") -> None:
        """Raise ValueError unless the shape matches (None = any size) and, optionally, all finite."""
        if len(shape) != len(self.shape) or any(
            want is not None and want != got for want, got in zip(shape, self.shape, strict=True)
        ):
            want_s = "x".join("N" if s is None else str(s) for s in shape)
            raise ValueError(f"{name} must have shape {want_s}, got {self.shape}")
        if finite and self.dtype[1] == "f" and not np.all(np.isfinite(self.numpy())):
            raise ValueError(f"{name} contains NaN or inf")


def is_finite(values: Any) -> bool:
    """True when every value is a finite number."""
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))
