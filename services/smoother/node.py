"""Smoother node: raw skeleton frames in, Holt-smoothed frames out."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocol.arrays import NDArray, surely_finite
from protocol.messages import Header, SkeletonFrame
from services.runtime import Node, NodeConfig
from services.smoother.holt import DEFAULT_ALPHA, DEFAULT_GAMMA, DEFAULT_MAX_GAP, HoltFilter
from services.smoother.params import (
    CRITERIA,
    JointFactors,
    check_factor,
    check_joint_factors,
    factor_arrays,
    parse_joint_factors,
    read_tuning,
)


@dataclass
class SmootherConfig(NodeConfig):
    alpha: float = DEFAULT_ALPHA  # level smoothing factor (thesis eq. 4.11), joints not set per joint
    gamma: float = DEFAULT_GAMMA  # trend smoothing factor (thesis eq. 4.12), joints not set per joint
    params: str = ""  # `lfd tune-smoother --json` file: alpha and gamma for the joints it tuned
    params_criterion: str = "balanced"  # which optimum of the params file (balanced, forecast_mse.global, ...)
    joints: JointFactors | str = field(default_factory=dict)  # per joint, over params: [smoother.joints.HandRight] alpha = 0.78, or HandRight.alpha=0.78,...
    max_gap_s: float = DEFAULT_MAX_GAP  # a joint unseen this long restarts its filter
    forecast_steps: float = 0.0  # publish S_t + k b_t (latency compensation); 0 = S_t

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("alpha", "gamma"):
            setattr(self, name, check_factor(name, getattr(self, name)))
        if self.max_gap_s <= 0 or self.forecast_steps < 0:
            raise ValueError("max_gap_s must be positive and forecast_steps >= 0")
        if self.params_criterion not in CRITERIA:
            raise ValueError(f"params_criterion must be one of {', '.join(CRITERIA)}, "
                             f"got {self.params_criterion!r}")
        given = (parse_joint_factors(self.joints) if isinstance(self.joints, str)
                 else check_joint_factors(self.joints))
        # The resolved table replaces what was given, so the running config (info/smoother,
        # `lfd describe smoother`) shows every per-joint factor, the file's included.
        tuned = read_tuning(self.params, self.params_criterion) if self.params else {}
        self.joints = {j: {**tuned.get(j, {}), **given.get(j, {})}
                       for j in dict.fromkeys([*tuned, *given])}

    def factor_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Alpha and gamma per Kinect joint, shape (25,) each."""
        assert isinstance(self.joints, dict)  # made a table by __post_init__
        return factor_arrays(self.alpha, self.gamma, self.joints)


class SmootherNode(Node):
    """Turns sensors/skeleton/raw into sensors/skeleton/smoothed (Holt, per joint and axis)."""

    kind = "smoother"
    Config = SmootherConfig
    inputs = ("skeleton_raw",)
    outputs = ("skeleton_smoothed",)
    config: SmootherConfig

    async def setup(self) -> None:
        c = self.config
        alpha, gamma = c.factor_arrays()
        self.filter = HoltFilter(alpha=alpha, gamma=gamma, max_gap=c.max_gap_s)
        self.out = self.publisher(self.keys.skeleton_smoothed, express=True)
        # FIFO, not latest: the filter must see every frame or its trend is wrong. Inline:
        # a frame is smoothed on Zenoh's thread when the loop is idle (the teach path's
        # latency), which is safe as the loop does nothing else with the filter.
        self.subscribe(self.keys.skeleton_raw, self.on_frame, delivery="fifo", maxsize=300,
                       inline=True)

    def on_frame(self, key: str, frame: SkeletonFrame) -> None:
        states = frame.states.numpy()
        smoothed = self.filter.update(frame.header.stamp_ns * 1e-9, frame.positions.numpy(), states)
        if self.config.forecast_steps:
            smoothed = self.filter.forecast(self.config.forecast_steps)
        if surely_finite(smoothed):  # every joint has an estimate: states pass through
            out_states = frame.states
        else:  # a joint never measured stays NaN and is published as not tracked
            seen = np.isfinite(smoothed).all(axis=1)
            out_states = NDArray.of(np.where(seen, states, 0).astype(np.uint8))
        self.out.put(SkeletonFrame(
            header=Header(stamp_ns=frame.header.stamp_ns, frame_id=frame.header.frame_id),
            positions=NDArray.of(smoothed), states=out_states, body_id=frame.body_id))
