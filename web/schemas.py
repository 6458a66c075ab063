"""The bodies a client may send, as pydantic models: the one place they are validated.

Everything a browser or a script posts goes through ``model_validate_json`` on one of these
models before anything touches the blackboard, so a bad body is a 4xx with a reason and
never reaches an actor. The models are strict (a string is not a number, a boolean is not a
number), forbid unknown fields (a typo is an error, not a silently ignored key) and reject
non-finite numbers. ``GET /api/schema`` serves their JSON schemas.

Checks that need the world (a goal must lie inside the map and clear of its walls) read
the map from the validation context, so one ``ValidationError`` carries every reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, model_validator

from robocog.geometry import point_segment_distance

Finite = Annotated[float, Field(allow_inf_nan=False)]
Angle = Annotated[float, Field(allow_inf_nan=False, ge=-2 * math.pi, le=2 * math.pi)]
Reach = Annotated[float, Field(allow_inf_nan=False, ge=-2.0, le=2.0)]

MAX_BODY_BYTES = 4096  # every control body is a handful of numbers


class Body(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


@dataclass(frozen=True)
class MapContext:
    """What a goal is checked against: the map's segments (M, 4) in metres, world frame,
    and the clearance a goal needs from them (the planner's: robot radius + half a wall +
    its margin), metres."""

    segments: NDArray[np.float64]
    clearance_m: float

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the segments, metres."""
        xs = self.segments[:, [0, 2]]
        ys = self.segments[:, [1, 3]]
        return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())


class GoalRequest(Body):
    """``POST /api/goal``: drive the base to ``(x, y)``, metres, world frame, optionally
    standing at heading ``yaw`` (rad) there.

    Posted as a ``goal`` event for the planner. The goal must lie inside the map's bounds
    and clear of every map segment by the robot's radius plus half a wall (segments are
    wall centre lines) plus the planner's margin.
    """

    x: Finite = Field(description="metres, world frame")
    y: Finite = Field(description="metres, world frame")
    yaw: Finite | None = Field(default=None, description="final heading, rad, world (optional)")

    def event_data(self) -> dict[str, float]:
        """The ``goal`` event's payload: x, y, and yaw when given."""
        data = {"x": self.x, "y": self.y}
        if self.yaw is not None:
            data["yaw"] = self.yaw
        return data

    @model_validator(mode="after")
    def _in_free_space(self, info: ValidationInfo) -> GoalRequest:
        context = info.context.get("map") if isinstance(info.context, dict) else None
        if context is None:
            return self
        xmin, ymin, xmax, ymax = context.bounds
        if not (xmin <= self.x <= xmax and ymin <= self.y <= ymax):
            raise ValueError(
                f"goal ({self.x:.3f}, {self.y:.3f}) is outside the map "
                f"[{xmin:g}, {xmax:g}] x [{ymin:g}, {ymax:g}] m"
            )
        distance = float(point_segment_distance(np.array([self.x, self.y]), context.segments).min())
        if distance < context.clearance_m:
            raise ValueError(
                f"goal ({self.x:.3f}, {self.y:.3f}) is {distance:.3f} m from a wall; "
                f"the robot needs {context.clearance_m:.3f} m"
            )
        return self


class StopRequest(Body):
    """``POST /api/stop`` (body optional): halt the base; posted as a ``stop`` event."""

    reason: str = Field(default="web", max_length=200)


class ResumeRequest(Body):
    """``POST /api/resume`` (body optional): undo a stop; posted as a ``resume`` event."""

    reason: str = Field(default="web", max_length=200)


class ArmTargetRequest(Body):
    """``POST /api/arm/target``: a hand pose for the arm; posted as an ``arm_target`` event.

    Position in metres and roll-pitch-yaw in radians (URDF convention: fixed axes x, y, z),
    in the ``base_link`` frame; positions are bounded to 2 m from the base.
    """

    x: Reach
    y: Reach
    z: Reach
    roll: Angle = 0.0
    pitch: Angle = 0.0
    yaw: Angle = 0.0
    frame: Literal["base_link"] = "base_link"


class PingMessage(Body):
    """WebSocket client -> server: ``{"type": "ping", "id": n}``; answered by a ``pong``."""

    type: Literal["ping"]
    id: Annotated[int, Field(ge=0, le=2**53)] = 0


CONTROL_BODIES: dict[str, type[Body]] = {
    "POST /api/goal": GoalRequest,
    "POST /api/stop": StopRequest,
    "POST /api/resume": ResumeRequest,
    "POST /api/arm/target": ArmTargetRequest,
}


def schemas() -> dict[str, Any]:
    """The JSON schemas of every body a client may send (``GET /api/schema``)."""
    return {
        "requests": {route: model.model_json_schema() for route, model in CONTROL_BODIES.items()},
        "websocket": {"client": PingMessage.model_json_schema()},
        "max_body_bytes": MAX_BODY_BYTES,
        "auth": "control requests need 'Authorization: Bearer <token>'",
    }
