"""The `web` actor: the agent's end of the web server's capability (``web.port.WebPort``).

The HTTP/WebSocket server runs in its own thread; this actor is how it meets the run. At
its rate, after every other actor of the instant, it posts the control requests the server
queued (from the client ``web``, as ``goal``/``stop``/``resume``/``arm_target`` events that
the planner, controller and arm actor handle) and publishes a copy-on-write snapshot of the
blackboard for the server to read. Both are O(1) per step apart from the requests; a
client can fill the bounded queue, never make this step wait.

It holds the raw store (like the evaluator, infrastructure rather than an algorithm): the
page shows ground truth when the run is an evaluated simulation, and the raw store does not
count as a reader of ``truth/``.
"""

from __future__ import annotations

from actors.runtime import Actor, ActorContext
from blackboard import Blackboard
from web.port import Bridge, WebPort


class WebBridgeActor(Actor):
    name = "web"
    priority = 1000  # last in each instant: the snapshot has every actor's writes
    writes = ()
    reads = ()

    def __init__(self, port: WebPort, bb: Blackboard, rate_hz: float = 50.0) -> None:
        self.port, self.store, self.rate_hz = port, bb, rate_hz
        self.bridge: Bridge | None = None

    def setup(self, ctx: ActorContext) -> None:
        if self.bridge is None:
            self.bridge = Bridge(self.port, self.store, ctx.bb)
            self.bridge.publish(force=True)

    def step(self, ctx: ActorContext) -> None:
        assert self.bridge is not None
        self.bridge.step()

    def teardown(self, ctx: ActorContext) -> None:
        """At the end of the run (or after a crash): publish what the run looks like now."""
        if self.bridge is not None:
            self.bridge.publish(force=True)

    def close(self) -> None:
        """The run is over: publish its last state and refuse further control requests."""
        if self.bridge is not None:
            self.bridge.close()
        else:
            self.port.close()
