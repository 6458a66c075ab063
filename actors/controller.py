"""The `controller` actor: the single writer of the base velocity command ``cmd/base``.

Today it forwards the task's tele-operation command (``task/teleop``); a ``stop`` event
halts the base until ``resume``. Path following (paper eq. 1) plugs in here, so whatever
drives the base goes through one place that can stop it.
"""

from __future__ import annotations

from actors.runtime import Actor, ActorContext
from robocog.messages import Twist


class ControllerActor(Actor):
    name = "controller"
    priority = 30
    rate_hz = 20.0
    writes = ("cmd/base", "controller/state")

    def __init__(self) -> None:
        self._stopped = False
        self._events = None

    def setup(self, ctx: ActorContext) -> None:
        self._events = ctx.bb.queue(["stop", "resume"])

    def step(self, ctx: ActorContext) -> None:
        assert self._events is not None
        for event in self._events.drain():
            self._stopped = event.type == "stop"
        teleop = ctx.bb.get("task/teleop", None)
        if self._stopped or teleop is None:
            command, mode = Twist(), "stopped" if self._stopped else "idle"
        else:
            command, mode = teleop, "teleop"
        ctx.bb.update({"cmd/base": command, "controller/state": mode})

    def teardown(self, ctx: ActorContext) -> None:
        ctx.bb.set("cmd/base", Twist())
        if self._events is not None:
            self._events.close()
