"""The `head` actor: points the pan/tilt camera where the arm wants to look (paper 2.6, step 1).

While the arm moves along its grid path the hand and the target must both stay inside the
camera's frustum, so that the visual servo can start as soon as the arm arrives. The arm
actor knows what matters (where the hand is by its joint feedback, where the target and its
marker are) and publishes one point, ``arm/state["look_at"]`` (base_link, metres); this actor
only turns that point into pan and tilt angles (:func:`look_at_angles`, on the URDF's head
chain) and commands them. It never reads images or truth.

Keys written: ``cmd/joints/head`` (``head_pan_joint``, ``head_tilt_joint`` -> rad), and
``head/status`` ``{look_at, pan, tilt}`` (what was last commanded, so the arm can tell that
the head has taken up its latest point before it measures). Keys read: ``arm/state``, and
``task/look_at`` (base_link point) when the arm has nothing to look at (a task searching a
table).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from actors.runtime import Actor, ActorContext
from robocog.keys import CONTROL
from robocog.geometry import Array, invert_transform
from robocog.urdf import UrdfModel, parse_urdf

PAN_JOINT = "head_pan_joint"
TILT_JOINT = "head_tilt_joint"
CAMERA_FRAME = "camera_optical_frame"


def look_at_angles(
    model: UrdfModel,
    point: Sequence[float] | Array,
    start_tilt: float = 0.0,
    iterations: int = 6,
) -> tuple[float, float]:
    """(pan, tilt) rad that put ``point`` (3,) metres, base_link, on the camera's optical axis.

    The head's camera sits in the vertical plane through the pan axis, so the pan is the
    point's azimuth about that axis. The tilt is a fixed-point iteration on the URDF's own
    head chain (each step turns it by the point's elevation as the camera sees it), which
    converges fast because the camera is only centimetres off the tilt axis. Angles are
    clipped to the joint limits.
    """
    target = np.append(np.asarray(point, dtype=float), 1.0)
    limits = {name: (model.joints[name].limits.lower, model.joints[name].limits.upper)
              for name in (PAN_JOINT, TILT_JOINT)}
    pan_frame = model.link_pose(model.joints[PAN_JOINT].parent) @ model.joints[PAN_JOINT].origin
    x, y, _ = (invert_transform(pan_frame) @ target)[:3]
    pan = float(np.clip(math.atan2(y, x), *limits[PAN_JOINT]))
    tilt = start_tilt
    for _ in range(iterations):
        base_T_camera = model.link_pose(CAMERA_FRAME, {PAN_JOINT: pan, TILT_JOINT: tilt})
        x, y, z = (invert_transform(base_T_camera) @ target)[:3]  # optical: x right, y down
        tilt = float(np.clip(tilt + math.atan2(y, math.hypot(x, z)), *limits[TILT_JOINT]))
    return pan, tilt


class HeadActor(Actor):
    """Commands the head to look at the arm's ``look_at`` point (see the module docstring)."""

    name = "head"
    stage = CONTROL
    writes = ("cmd/joints/head", "head/*")
    reads = ("arm/state", "task/look_at")

    def __init__(self, urdf_path: str | Path, rate_hz: float = 20.0):
        self.model = parse_urdf(urdf_path)
        self.rate_hz = rate_hz
        self._point: tuple[float, ...] | None = None
        self._angles = (0.0, 0.0)

    def step(self, ctx: ActorContext) -> None:
        state: dict[str, Any] = ctx.bb.get("arm/state", None) or {}
        point = state.get("look_at")
        if point is None:
            point = ctx.bb.get("task/look_at", None)  # a task looking around (bring)
        if point is None:
            return
        point = tuple(round(float(v), 6) for v in point)
        if point == self._point:
            return
        self._point = point
        self._angles = look_at_angles(self.model, point, start_tilt=self._angles[1])
        pan, tilt = self._angles
        ctx.bb.update(
            {
                "cmd/joints/head": {PAN_JOINT: pan, TILT_JOINT: tilt},
                "head/status": {"look_at": list(point), "pan": pan, "tilt": tilt},
            }
        )
