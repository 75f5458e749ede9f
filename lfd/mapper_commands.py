"""``lfd map``: skeleton-joint mapping of a Kinect CSV recording to Baxter arm angles.

``lfd/cli.py`` calls :func:`register`; ``func`` returns the exit code (0 ok, 1 bad input
or I/O failure).
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from lfd.smoother_commands import read_input
from protocol.baxter import ARMS
from services.mapper.skeleton_map import (
    MAPPED_JOINTS,
    REASON_TEXT,
    MapperConfig,
    Reason,
    map_batch,
)
from services.runtime.argtypes import positive_float, unit_float
from services.smoother.holt import DEFAULT_ALPHA, DEFAULT_GAMMA, DEFAULT_MAX_GAP, smooth_recording

COLUMNS = ("t",) + tuple(f"{arm}_{j}" for arm in ARMS for j in MAPPED_JOINTS)


def format_rows(t: np.ndarray, angles: np.ndarray, ok: np.ndarray) -> list[str]:
    """CSV lines (header first): t, then S0, S1, E0, E1 per robot arm; empty fields for an arm
    that could not be mapped in that frame."""
    lines = [",".join(COLUMNS)]
    for i in range(t.shape[0]):
        fields = [f"{t[i]:.6f}"]
        for k in range(len(ARMS)):
            if ok[i, k]:
                fields += [f"{v:.6f}" for v in angles[i, k, :4]]
            else:
                fields += [""] * 4
        lines.append(",".join(fields))
    return lines


def run_map(args: argparse.Namespace) -> int:
    """Map every frame and write the joint angles (radians)."""
    try:
        cfg = MapperConfig(mirror=args.mirror, clamp=not args.no_clamp,
                           signed_s0=args.signed_s0,
                           signed_e0=args.signed_e0)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    rec = read_input(args.input, args.strict)
    if rec is None:
        return 1
    positions, states = rec.positions, rec.states
    if args.smooth:
        s, have = smooth_recording(rec.t, positions, states, alpha=args.alpha, gamma=args.gamma,
                                   max_gap=args.max_gap)
        # Held joints carry the filter's estimate, so they count as present for the mapping;
        # joints with no estimate yet stay missing.
        positions = np.where(have[:, :, None], s, np.nan)
        states = None
    res = map_batch(positions, states, cfg)
    try:
        Path(args.output).write_text("\n".join(format_rows(rec.t, res.angles, res.ok)) + "\n",
                                     encoding="utf-8")
    except OSError as exc:
        print(f"error: cannot write {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    n = rec.n_frames
    failed = int((~res.ok.all(axis=1)).sum())
    print(f"mapped {n} frames -> {args.output}: {n - failed} with both arms, {failed} with an "
          f"arm that could not be mapped" + (" (mirror mode)" if args.mirror else ""))
    for k, arm in enumerate(ARMS):
        counts = Counter(int(c) for c in res.reason[:, k] if c != Reason.OK)
        for code, cnt in sorted(counts.items()):
            print(f"  robot {arm} arm: {cnt} frames: {REASON_TEXT[Reason(code)]}"
                  + (" undefined" if code in (Reason.UPPER_ARM_ALONG_BODY,
                                             Reason.ARM_STRAIGHT) else ""))
    if cfg.clamp:
        clamped = int((res.ok[:, :, None] & (res.raw != res.angles)).any(axis=2).sum())
        if clamped:
            print(f"  {clamped} arm-frames clamped to Baxter's joint limits")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``map`` to the ``lfd`` command."""
    p = subparsers.add_parser(
        "map", help="map a Kinect CSV recording to Baxter arm angles",
        description="Map each frame of a Kinect v2 CSV recording to Baxter S0, S1, E0, E1 for "
                    "both arms with the skeleton-joint mapping (thesis eq. 4.1-4.10) and write "
                    "t,right_s0..right_e1,left_s0..left_e1 in radians (t in seconds from the "
                    "first frame); an arm that cannot be mapped in a frame gets empty fields.")
    p.add_argument("input", metavar="IN.csv", help="Kinect CSV recording")
    p.add_argument("-o", "--output", required=True, metavar="OUT.csv", help="joint angle CSV")
    p.add_argument("--smooth", action="store_true", help="Holt-smooth the skeleton first")
    p.add_argument("--alpha", type=unit_float, default=DEFAULT_ALPHA,
                   help=f"smoothing factor with --smooth (default {DEFAULT_ALPHA})")
    p.add_argument("--gamma", type=unit_float, default=DEFAULT_GAMMA,
                   help=f"trend factor with --smooth (default {DEFAULT_GAMMA})")
    p.add_argument("--max-gap", type=positive_float, default=DEFAULT_MAX_GAP, metavar="S",
                   help=f"smoother restart gap with --smooth (default {DEFAULT_MAX_GAP} s)")
    p.add_argument("--mirror", action="store_true",
                   help="mirror mode: the teacher's right arm drives the robot's left arm")
    p.add_argument("--no-clamp", action="store_true",
                   help="do not clamp to Baxter's joint limits")
    p.add_argument("--signed-s0", action="store_true",
                   help="signed shoulder angle (no fold for reaches across the body)")
    p.add_argument("--signed-e0", action="store_true",
                   help="signed elbow roll (forearm inwards vs outwards)")
    p.add_argument("--strict", action="store_true", help="fail on the first malformed line")
    p.set_defaults(func=run_map)
