"""Read and write Kinect v2 skeleton recordings in the CSV format of ``data/kinect-gestures``.

One frame per line: a timestamp in 100 ns ticks, then 25 joints x (x, y, z, state) in the
Kinect camera frame (metres; x to the sensor's left, y up, z out of the sensor), then a
trailing comma. Joint order and tracking states come from :mod:`protocol.kinect`.

Malformed lines are reported (line number and reason) and skipped, or, with
``strict=True``, raise :class:`KinectCsvError` naming the file and the line.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol.kinect import INFERRED, N_JOINTS, NOT_TRACKED, TRACKED

TICKS_PER_SECOND = 10_000_000  # Kinect timestamps are in 100 ns ticks
N_FIELDS = 1 + 4 * N_JOINTS  # timestamp + 25 x (x, y, z, state)
_VALID_STATES = frozenset((NOT_TRACKED, INFERRED, TRACKED))


class KinectCsvError(ValueError):
    """A malformed line in strict mode (or an unreadable file); names the file and line."""

    def __init__(self, source: str, line: int, reason: str) -> None:
        super().__init__(f"{source}:{line}: {reason}")
        self.source = source
        self.line = line
        self.reason = reason


@dataclass(frozen=True)
class SkippedLine:
    """One line that was not read, with its 1-based line number and why."""

    line: int
    reason: str


@dataclass
class KinectRecording:
    """A recording as arrays: ``t`` (T,) seconds from the first frame, ``ticks`` (T,) raw
    timestamps, ``positions`` (T, 25, 3) float64 metres, ``states`` (T, 25) int8."""

    source: str
    ticks: np.ndarray
    t: np.ndarray
    positions: np.ndarray
    states: np.ndarray
    skipped: list[SkippedLine] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return int(self.t.shape[0])


def _parse_line(text: str) -> tuple[int, list[float], list[int]] | str:
    """Fields of one line, or the reason it is malformed (a string)."""
    parts = text.split(",")
    # The writer puts a comma after the last field; accept lines without it too.
    if parts and parts[-1].strip() == "":
        parts = parts[:-1]
    if len(parts) != N_FIELDS:
        return f"expected {N_FIELDS} fields (+ trailing comma), got {len(parts)}"
    try:
        ticks = int(parts[0])
    except ValueError:
        return f"timestamp {parts[0].strip()!r} is not an integer tick count"
    values: list[float] = []
    states: list[int] = []
    for j in range(N_JOINTS):
        base = 1 + 4 * j
        for k in range(3):
            raw = parts[base + k]
            try:
                v = float(raw)
            except ValueError:
                return f"joint {j} coordinate {'xyz'[k]}: {raw.strip()!r} is not a number"
            if math.isinf(v):
                # NaN is a legitimate "no value"; infinity only comes from corruption.
                return f"joint {j} coordinate {'xyz'[k]} is infinite"
            values.append(v)
        raw = parts[base + 3]
        try:
            s = int(raw)
        except ValueError:
            return f"joint {j} tracking state {raw.strip()!r} is not an integer"
        if s not in _VALID_STATES:
            return f"joint {j} tracking state {s} not in (0, 1, 2)"
        states.append(s)
    return ticks, values, states


def parse_kinect_lines(lines: Iterable[str], *, source: str = "<lines>",
                       strict: bool = False) -> KinectRecording:
    """Parse CSV lines (already split) into a :class:`KinectRecording`.

    Blank lines are ignored; a frame whose timestamp does not increase is malformed, because
    ``t`` must be monotonic for the smoother's gap logic.
    """
    all_ticks: list[int] = []
    all_values: list[list[float]] = []
    all_states: list[list[int]] = []
    skipped: list[SkippedLine] = []
    for number, text in enumerate(lines, start=1):
        text = text.strip()
        if not text:
            continue
        parsed = _parse_line(text)
        if isinstance(parsed, tuple) and all_ticks and parsed[0] <= all_ticks[-1]:
            parsed = f"timestamp {parsed[0]} does not increase (previous {all_ticks[-1]})"
        if isinstance(parsed, str):
            if strict:
                raise KinectCsvError(source, number, parsed)
            skipped.append(SkippedLine(number, parsed))
            continue
        ticks, values, states = parsed
        all_ticks.append(ticks)
        all_values.append(values)
        all_states.append(states)
    n = len(all_ticks)
    ticks_arr = np.asarray(all_ticks, dtype=np.int64).reshape(n)
    t = ((ticks_arr - ticks_arr[0]) / TICKS_PER_SECOND if n else np.zeros(0)).astype(np.float64)
    positions = np.asarray(all_values, dtype=np.float64).reshape(n, N_JOINTS, 3)
    states_arr = np.asarray(all_states, dtype=np.int8).reshape(n, N_JOINTS)
    return KinectRecording(source, ticks_arr, t, positions, states_arr, skipped)


def read_kinect_csv(path: str | os.PathLike[str], *, strict: bool = False) -> KinectRecording:
    """Read a Kinect CSV file; malformed lines are skipped and listed in ``skipped``."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise KinectCsvError(str(p), 0, f"not UTF-8 text ({exc.reason})") from exc
    return parse_kinect_lines(text.splitlines(), source=str(p), strict=strict)


def seconds_to_ticks(t: np.ndarray, t0_ticks: int = 0) -> np.ndarray:
    """Seconds from the first frame back to absolute 100 ns ticks."""
    return t0_ticks + np.rint(np.asarray(t, dtype=np.float64) * TICKS_PER_SECOND).astype(np.int64)


def format_kinect_lines(ticks: np.ndarray, positions: np.ndarray, states: np.ndarray,
                        *, digits: int = 9) -> list[str]:
    """Lines (without newline) in the recording format. ``digits`` significant digits keep
    the recorded 6-digit values exact on a read/write round trip."""
    ticks = np.asarray(ticks, dtype=np.int64)
    positions = np.asarray(positions, dtype=np.float64)
    states = np.asarray(states)
    n = ticks.shape[0]
    if positions.shape != (n, N_JOINTS, 3) or states.shape != (n, N_JOINTS):
        raise ValueError(f"shapes do not match: ticks {ticks.shape}, positions "
                         f"{positions.shape} (want ({n}, {N_JOINTS}, 3)), states {states.shape}")
    fmt = f"{{:.{digits}g}}"
    lines = []
    for i in range(n):
        fields = [str(int(ticks[i]))]
        for j in range(N_JOINTS):
            x, y, z = positions[i, j]
            fields += [fmt.format(x), fmt.format(y), fmt.format(z), str(int(states[i, j]))]
        lines.append(",".join(fields) + ",")
    return lines


def write_kinect_csv(path: str | os.PathLike[str], ticks: np.ndarray, positions: np.ndarray,
                     states: np.ndarray, *, digits: int = 9) -> None:
    """Write frames in the recording format (trailing comma, ``\\n`` line ends)."""
    lines = format_kinect_lines(ticks, positions, states, digits=digits)
    Path(path).write_text("".join(line + "\n" for line in lines), encoding="utf-8")


def shared_data_dir() -> Path | None:
    """The ``kinect-gestures`` data directory, or None when it is absent.

    ``$LFD_SHARED_DIR`` wins; otherwise ``../shared`` next to the repository root.
    """
    env = os.environ.get("LFD_SHARED_DIR")
    base = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared"
    path = base / "data" / "kinect-gestures"
    return path if path.is_dir() else None
