"""Perception node: head camera RGB-D frames in, coloured blocks in the base frame out."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import numpy as np

from protocol.cameras import Intrinsics
from protocol.messages import CameraFrame, Header, ObjectDetection, ObjectDetections
from protocol.workcell import OBSTACLE
from services.perception.color_tracker import (
    COLOR_PRESETS,
    ColorSpec,
    Detection,
    TrackerConfig,
    track,
)
from services.runtime import Node, NodeConfig
from services.runtime.clock import stamp_order


@dataclass
class PerceptionConfig(NodeConfig):
    camera: str = "head_camera"  # camera whose rgb and depth keys are read
    objects: list[str] = field(default_factory=lambda: ["block_a:red", "block_b:blue"])  # label:colour pairs (colour from the presets red, blue, green, yellow or from colors)
    colors: dict[str, list[list[int]]] = field(default_factory=dict)  # extra or replaced colours: name -> HSV boxes [h_lo, s_lo, v_lo, h_hi, s_hi, v_hi] (H 0-180)
    block_height: float = 0.025  # m; report block centres, half this below the seen top face (0: the top face)
    # The obstacle wall (16 cm) seen end-on spans more depth than a block: at the tracker's
    # 0.05 m it lost pixels and was located up to 9.4 mm off; 0.9 mm at 0.15 m (20 layouts).
    depth_tolerance_by_label: dict[str, float] = field(default_factory=lambda: {OBSTACLE: 0.15})  # m; a label's own depth window (blob pixels farther from its median depth drop), instead of the tracker's 0.05 m
    max_objects: int = 1  # blobs reported per label, largest first
    min_area_px: float = 8.0  # smaller blobs are noise
    close_px: int = 3  # morphological close kernel (px); <= 1 = off
    open_px: int = 0  # morphological open kernel (px); <= 1 = off
    max_depth: float = 8.0  # m; farther depth readings are invalid
    min_valid_fraction: float = 0.5  # of a blob's pixels need valid depth, else it is not reported
    max_pair_skew_s: float = 0.005  # rgb and depth frames whose stamps differ less are one frame
    max_rate_hz: float = 0.0  # process at most this many frame pairs per second (0: all it can)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.camera or "/" in self.camera:
            raise ValueError(f"camera must be a camera name, got {self.camera!r}")
        if self.max_pair_skew_s < 0 or self.max_rate_hz < 0:
            raise ValueError("max_pair_skew_s and max_rate_hz must be >= 0")
        self.specs()  # validates objects, colors and the blob fields
        self.tracker_config()

    def specs(self) -> list[ColorSpec]:
        """One ColorSpec per ``label:colour`` entry."""
        palette = {**COLOR_PRESETS, **{k: tuple(tuple(r) for r in v) for k, v in self.colors.items()}}
        out, labels = [], set()
        for entry in self.objects:
            label, sep, color = entry.partition(":")
            if not sep or not label or color not in palette:
                raise ValueError(f"objects entry {entry!r} must be label:colour with a colour "
                                 f"from {', '.join(sorted(palette))}")
            if label in labels:
                raise ValueError(f"objects: label {label!r} given twice")
            labels.add(label)
            out.append(ColorSpec(label, palette[color], max_objects=self.max_objects,
                                 min_area_px=self.min_area_px, block_height=self.block_height,
                                 depth_tolerance=self.depth_tolerance_by_label.get(label)))
        if not out:
            raise ValueError("objects must name at least one label:colour")
        return out

    def tracker_config(self) -> TrackerConfig:
        return TrackerConfig(close_px=self.close_px, open_px=self.open_px,
                             max_depth=self.max_depth, min_valid_fraction=self.min_valid_fraction)


def image(frame: CameraFrame) -> np.ndarray:
    """The frame's pixels as an array: (H, W, 3) uint8 or (H, W) float32 depth in metres."""
    if frame.encoding == "rgb8":
        return np.frombuffer(frame.data, np.uint8).reshape(frame.height, frame.width, 3)
    if frame.encoding == "32FC1":
        return np.frombuffer(frame.data, "<f4").reshape(frame.height, frame.width)
    raise ValueError(f"unsupported encoding {frame.encoding!r}")


def to_message(det: Detection) -> ObjectDetection:
    return ObjectDetection(label=det.label, position=[float(v) for v in det.position],
                           pixel=[float(det.pixel[0]), float(det.pixel[1])], yaw=float(det.yaw),
                           area_px=float(det.area_px), confidence=float(det.confidence))


class PerceptionNode(Node):
    """Turns a camera's rgb + depth frames into perception/objects: HSV colour blobs per label,
    back-projected with the depth and located in the robot base frame (thesis §5.2.1)."""

    kind = "perception"
    Config = PerceptionConfig
    inputs = ("camera_rgb", "camera_depth")
    outputs = ("objects",)
    config: PerceptionConfig

    async def setup(self) -> None:
        c = self.config
        self.specs = c.specs()
        self.tracker = c.tracker_config()
        self.rgb_key = self.keys.camera(c.camera, "rgb")
        self.depth_key = self.keys.camera(c.camera, "depth")
        self.latest: dict[str, CameraFrame] = {}
        self.used = {self.rgb_key: -1, self.depth_key: -1}  # stamp of the last frame used
        self.frames_processed = 0
        self.unpaired_or_bad = 0  # pairs refused (sizes differ)
        self.track_failures = 0
        self.new_frame = asyncio.Event()
        self.out = self.publisher(self.keys.objects)
        # Latest-value (sensor keys): when tracking is slower than the camera, old frames
        # are skipped, never queued.
        self.subscribe(self.rgb_key, self.on_frame)
        self.subscribe(self.depth_key, self.on_frame)

    def on_frame(self, key: str, frame: CameraFrame) -> None:
        want = "rgb8" if key == self.rgb_key else "32FC1"
        if frame.encoding != want:
            self.counters.bad_payload(key, f"{key}: encoding {frame.encoding!r}, expected {want!r}")
            return
        self.latest[key] = frame
        self.new_frame.set()

    def _pair(self) -> tuple[CameraFrame, CameraFrame] | None:
        """The newest rgb and depth frames if they belong together and neither was used."""
        rgb, depth = self.latest.get(self.rgb_key), self.latest.get(self.depth_key)
        if rgb is None or depth is None:
            return None
        t_rgb, t_depth = rgb.header.stamp_ns, depth.header.stamp_ns
        if stamp_order(min(self.used.values()), max(t_rgb, t_depth)) == "reset":
            # The camera's clock went back (a restarted simulator): start pairing afresh.
            self.used = {self.rgb_key: -1, self.depth_key: -1}
        if t_rgb <= self.used[self.rgb_key] or t_depth <= self.used[self.depth_key]:
            return None  # one of them was already used: wait for its successor
        if abs(t_rgb - t_depth) > self.config.max_pair_skew_s * 1e9:
            return None  # the partner of the newer one is still on its way
        self.used[self.rgb_key], self.used[self.depth_key] = t_rgb, t_depth
        if (rgb.width, rgb.height) != (depth.width, depth.height):
            self.unpaired_or_bad += 1  # counted, not logged: it would repeat every frame
            self.counters.last_error = (f"rgb {rgb.width}x{rgb.height} and depth "
                                        f"{depth.width}x{depth.height} differ: not registered")
            return None
        return rgb, depth

    def detect(self, rgb: CameraFrame, depth: CameraFrame) -> ObjectDetections:
        """Run the tracker on one pair (called in a worker thread: OpenCV releases the GIL)."""
        # The pixels come from the colour image and the depth is registered to it, so the
        # colour frame's intrinsics and pose apply.
        intr = Intrinsics(rgb.fx, rgb.fy, rgb.cx, rgb.cy, rgb.width, rgb.height)
        dets = track(image(rgb), image(depth), intr, np.asarray(rgb.position),
                     np.asarray(rgb.orientation), self.specs, self.tracker)
        return ObjectDetections(
            header=Header(stamp_ns=rgb.header.stamp_ns, frame_id="base"), camera=rgb.camera,
            objects=[to_message(d) for d in dets], camera_position=list(rgb.position),
            camera_orientation=list(rgb.orientation))

    async def main(self) -> None:
        period = 1.0 / self.config.max_rate_hz if self.config.max_rate_hz > 0 else 0.0
        while True:
            await self.new_frame.wait()
            self.new_frame.clear()
            pair = self._pair()
            if pair is None:
                continue
            started = time.monotonic()
            try:
                msg = await asyncio.to_thread(self.detect, *pair)
            except Exception as err:  # a frame the tracker chokes on must not stop the node
                self.track_failures += 1
                self.counters.last_error = f"tracking frame {pair[0].header.stamp_ns}: {err!r}"
                if self.track_failures == 1:  # once: a bad stream must not flood the log
                    self.log.exception("tracking failed on a frame (further failures counted)")
                continue
            self.out.put(msg)
            self.frames_processed += 1
            if period:
                await asyncio.sleep(max(0.0, period - (time.monotonic() - started)))
