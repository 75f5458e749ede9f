"""Numeric arrays on the wire: little-endian bytes plus shape and dtype.

Binary fields (``NDArray.data``, ``CameraFrame.data``) are typed :data:`Blob`: a
message built in Python holds whatever bytes-like object it was given (usually
``bytes``); a decoded message holds a read-only ``memoryview`` into the received
payload, so a 300 KB frame is not copied again on decode. Both work with
``len``, ``bytes()``, ``==``, slicing, ``hash`` and ``numpy.frombuffer``.
"""

from __future__ import annotations

import math
import sys
import warnings
from typing import Any

import msgspec
import numpy as np

# The dtypes allowed on the wire (little-endian numpy type strings).
ALLOWED_DTYPES = frozenset({"<f8", "<f4", "<i8", "<i4", "<i2", "|i1", "|u1", "<u2", "<u4", "|b1"})
# Item sizes looked up once: validation runs on every decode, np.dtype() per array is not free.
_ITEMSIZE = {d: np.dtype(d).itemsize for d in ALLOWED_DTYPES}
# Refuse arrays larger than this many bytes: a hostile payload must not exhaust memory.
MAX_ARRAY_BYTES = 64 * 1024 * 1024
# numpy 1.x's limit; also bounds the exact (big-int) size product below.
MAX_NDIM = 32

# msgspec decodes a ``memoryview`` field as a view into the input buffer (no copy); the
# view holds a reference to that buffer, so it stays valid as long as the message does.
# codec.decode only hands msgspec immutable ``bytes``, so the view can never change.
Blob = memoryview


def nbytes(data: bytes | bytearray | memoryview) -> int:
    """Size in bytes (``len`` of a memoryview counts items, not bytes)."""
    return data.nbytes if isinstance(data, memoryview) else len(data)


# Float dtypes and their struct formats: a small float array's finiteness is checked by
# summing a memoryview of it (any NaN or inf makes the sum non-finite), which costs a third
# of numpy's call overhead below _SUM_CHECK_MAX items. Only where the host's byte order is
# the wire's.
_FLOAT_FORMATS = {"<f8": "d", "<f4": "f"} if sys.byteorder == "little" else {}
_SUM_CHECK_MAX = 256


class NDArray(msgspec.Struct, frozen=True):
    """A numeric array: raw little-endian bytes, shape and numpy dtype string."""

    data: Blob  # bytes when built here, a read-only memoryview when decoded
    shape: list[int]
    dtype: str

    def __post_init__(self) -> None:
        # Runs on every decode and every construction: plain Python, no numpy.
        itemsize = _ITEMSIZE.get(self.dtype)
        if itemsize is None:
            raise ValueError(f"dtype {self.dtype!r} is not allowed (allowed: {sorted(ALLOWED_DTYPES)})")
        shape = self.shape
        if len(shape) > MAX_NDIM:
            raise ValueError(f"{len(shape)} dimensions exceed {MAX_NDIM}")
        # Python ints: a hostile shape cannot overflow into a small, matching product.
        expected = itemsize
        for n in shape:
            if n < 0:
                raise ValueError(f"negative dimension in shape {shape}")
            expected *= n
        size = nbytes(self.data)
        if size > MAX_ARRAY_BYTES:
            raise ValueError(f"array of {size} bytes exceeds {MAX_ARRAY_BYTES}")
        if expected != size:
            raise ValueError(f"shape {shape} of {self.dtype} needs {expected} bytes, got {size}")

    @classmethod
    def of(cls, array: Any, dtype: str | None = None) -> NDArray:
        """Wrap a numpy array (or anything array-like); ``dtype`` forces a wire type."""
        a = array if type(array) is np.ndarray else np.asarray(array)
        if dtype is not None:
            a = a.astype(np.dtype(dtype), copy=False)
        wire = a.dtype.str
        if wire not in _ITEMSIZE:  # big-endian or native-order spelling: make it little-endian
            a = a.astype(a.dtype.newbyteorder("<"), copy=False)
            wire = a.dtype.str
        # tobytes copies in C order whatever the array's layout.
        return cls(data=a.tobytes(), shape=list(a.shape), dtype=wire)

    def numpy(self) -> np.ndarray:
        """A read-only numpy view of the bytes."""
        return np.frombuffer(self.data, dtype=self.dtype).reshape(self.shape)

    def all_finite(self) -> bool:
        """True when no element is NaN or inf (integer arrays always are finite)."""
        fmt = _FLOAT_FORMATS.get(self.dtype)
        if fmt is None:
            if self.dtype[1] != "f":
                return True
        elif nbytes(self.data) <= _SUM_CHECK_MAX * _ITEMSIZE[self.dtype]:
            view = self.data if type(self.data) is memoryview else memoryview(self.data)
            if math.isfinite(sum(view.cast("B").cast(fmt))):
                return True
            # Not finite: some element is NaN or inf, or finite ones overflowed the sum.
        return bool(np.isfinite(self.numpy()).all())

    def expect(self, shape: tuple[int | None, ...], *, finite: bool = False, name: str = "array") -> None:
        """Raise ValueError unless the shape matches (None = any size) and, optionally, all finite."""
        got = self.shape
        ok = len(shape) == len(got)
        if ok:
            for want, n in zip(shape, got, strict=True):
                if want is not None and want != n:
                    ok = False
                    break
        if not ok:
            want_s = "x".join("N" if s is None else str(s) for s in shape)
            raise ValueError(f"{name} must have shape {want_s}, got {got}")
        if finite and not self.all_finite():
            raise ValueError(f"{name} contains NaN or inf")


# Huge finite values overflow surely_finite's dot product; the exact check then decides, so
# numpy's warning about it is noise (a hostile payload would print it into a node's log).
warnings.filterwarnings("ignore", "overflow encountered in dot", RuntimeWarning, __name__)


def surely_finite(a: np.ndarray) -> bool:
    """True only when every element of the float array ``a`` is finite, in one numpy call:
    a dot product is NaN or inf when some element is, and also, rarely, when huge finite
    values overflow it. False therefore means "check exactly" (``finite_array``), or take a
    path that handles non-finite values anyway. The hot paths' cheap test (give it a flat
    view made once to save the reshape)."""
    flat = a if a.ndim == 1 else a.reshape(-1)
    return math.isfinite(flat.dot(flat))


def finite_array(a: np.ndarray) -> bool:
    """No NaN or inf in the float array ``a``: exact, and one numpy call when that holds."""
    return surely_finite(a) or bool(np.isfinite(a).all())


def is_finite(values: Any) -> bool:
    """True when every value is a finite number."""
    if type(values) in (tuple, list):
        # A few plain numbers (intrinsics, poses, every decode): numpy's per-call overhead
        # would dominate. Anything else (nested, strings, huge ints) takes the numpy path.
        try:
            return all(map(math.isfinite, values))
        except (TypeError, OverflowError):
            pass
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))
