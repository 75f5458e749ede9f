"""`lfd sim` (run, picture or film the simulated Baxter) and `lfd skeleton-replay`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.runtime import config as cfg
from services.runtime.argtypes import non_negative_float, positive_float


def cmd_sim(args: argparse.Namespace) -> int:
    from sim_bridge import sim_tools

    try:
        if args.snapshot:
            sim_tools.snapshot(args.scene, args.snapshot, seed=args.seed)
        elif args.video:
            sim_tools.video(args.scene, args.video, duration=args.duration, seed=args.seed)
        else:
            sim_tools.run(args.scene, speed=args.speed, fast=args.fast, duration=args.duration,
                          seed=args.seed)
    except (FileNotFoundError, ValueError, OSError) as err:
        print(f"lfd sim: {err}", file=sys.stderr)
        return 2
    return 0


def cmd_skeleton_replay(args: argparse.Namespace) -> int:
    from lfd.bus_flags import bus_from_args
    from services.runtime import run_node
    from sim_bridge.skeleton_replay import SkeletonReplayConfig, SkeletonReplayNode

    if not Path(args.file).is_file():
        print(f"lfd skeleton-replay: no such file {args.file}", file=sys.stderr)
        return 2
    table = {"file": args.file, "rate_hz": args.rate, "speed": args.speed, "loop": args.loop,
             "hold_first_s": args.hold_first, "puppet": args.puppet}
    if args.name:
        table["name"] = args.name
    try:
        bus = bus_from_args(args)
        node_cfg = cfg.build(SkeletonReplayConfig, table, source="lfd skeleton-replay")
    except cfg.ConfigError as err:
        print(f"lfd skeleton-replay: {err}", file=sys.stderr)
        return 2
    return run_node(SkeletonReplayNode(node_cfg, bus).run())


def register(sub: argparse._SubParsersAction) -> None:
    from lfd.bus_flags import add_bus_flags

    p = sub.add_parser(
        "sim", help="run, picture or film the simulated Baxter (MuJoCo, no bus)",
        description="Run a scene with scripted arm motion and print the real-time factor "
                    "reached; or write a PNG (head camera | overview) with --snapshot, or an "
                    "mp4 with --video. For the robot on the bus use `lfd run sim_bridge`.")
    p.add_argument("--scene", default="assembly",
                   help="assembly, teach, grasp, or a path to an MJCF file (default assembly)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=positive_float, help="speed factor (default 1 = real time)")
    pace.add_argument("--fast", action="store_true", help="as fast as possible")
    p.add_argument("--duration", type=positive_float, default=10.0,
                   help="simulated seconds to run, or the video's length (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the block layout (default 0)")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--snapshot", metavar="FILE.png",
                     help="write a picture from the head camera and the overview camera")
    out.add_argument("--video", metavar="FILE.mp4", help="write a video of --duration seconds")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser(
        "skeleton-replay", help="play a recorded Kinect CSV onto sensors/skeleton/raw",
        description="Publish the frames of a Kinect v2 CSV recording (data/kinect-gestures "
                    "format) as SkeletonFrames with their tracking states, frame 'kinect', at "
                    "--rate frames/s or with the recorded timestamps (--rate 0).")
    p.add_argument("file", help="the Kinect CSV file")
    p.add_argument("--rate", type=non_negative_float, default=30.0,
                   help="frames per second; 0 = recorded timestamps (default 30)")
    p.add_argument("--speed", type=positive_float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="play again from the start, until Ctrl-C")
    p.add_argument("--hold-first", type=non_negative_float, default=0.0, metavar="S",
                   help="repeat the first frame for S seconds before playing (default 0)")
    p.add_argument("--puppet", action="store_true",
                   help="also pose the simulator's teaching puppet (sim/puppet) from the frames")
    p.add_argument("--name", help="node instance name (default skeleton_replay)")
    add_bus_flags(p)
    p.set_defaults(func=cmd_skeleton_replay)
