"""The actor runtime: a lockstep simulation clock, a supervisor, and per-actor statistics.

Why lockstep: the simulator is an actor too, so the only way to make a run a pure function
of its seed is to let sim time advance only after every actor due at that instant has
stepped. The clock counts integer ticks of the physics period, so rates never drift by
floating-point accumulation; each actor is due every ``round(physics_hz / rate_hz)`` ticks.
Within one instant actors step in data-flow order: by ``stage`` (sensors, mission,
estimation, planning, control, evaluation) and by their place in the stage, both from the
one table ``robocog.keys.PIPELINE``.

Each actor runs as its own asyncio task inside one task group: the clock hands it a tick
and waits until it reports the step done. Nothing outlives the run.

Hooks, and what happens when they fail:

* ``setup(ctx)`` runs once before the first step, and again after each restart.
* ``step(ctx)`` runs at the actor's rate. An exception is caught by the supervisor: it is
  logged, an ``actor_failed`` event is posted, ``teardown`` runs, and the actor sleeps a
  back-off (doubling, in sim time) before ``setup`` and stepping again. After
  ``max_restarts`` crashes the run stops and is reported as failed, naming the actor.
* ``teardown(ctx)`` runs once at the end of the run (and after a crash). It is shielded
  from cancellation, so a driver can always send zero velocity. Its own errors are logged.

Fault injection (a scenario's ``actor_crash``) is the runtime's own, explicit mechanism:
:meth:`Runtime.inject_crash` arms a crash for an actor at a sim time, and the actor's first
step due at or after it raises :class:`InjectedCrash` in its place, handled by the supervisor
like any other exception. No actor can reach this. Every successful ``setup`` after a crash
posts ``actor_restarted`` ``{actor, restarts}``.

Hooks may be plain functions or coroutines. Beside the actors, ``after_instant`` callables
run after every instant (and while paused) on the runtime's loop: the web bridge
(``web.port.Bridge``) publishes snapshots and posts queued control requests there, so the
web server needs no actor, no runtime and no store of its own. Per-actor statistics (ticks,
achieved rate in sim time, step time p50/p99 in wall time, overruns of the real-time period,
restarts) are published on the blackboard under ``stats/actors``.

Long: the clock, the supervisor, the statistics and declared access are one lifecycle of an
actor; splitting them would spread one state machine over several modules.
"""

from __future__ import annotations

import asyncio
import inspect
import time
import zlib
from collections.abc import Awaitable, Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import structlog

from blackboard import AccessError, Blackboard, Client
from robocog.running import Quantiles
from robocog.keys import CONTROL, ESTIMATION, EVALUATION, MISSION, PLANNING, SENSORS, step_rank

log = structlog.get_logger("robocog.runtime")


def actor_rng(seed: int, name: str) -> np.random.Generator:
    """A Generator for one actor: independent streams, stable across runs and processes."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


READ_TRUTH = "read_truth"  # the named capability to read ``truth/`` keys (evaluation only)
RESTRICTED_PREFIX = "truth/"


class InjectedCrash(RuntimeError):
    """What an actor 'raises' when the runtime injects a crash (``actor_crash`` fault)."""


@dataclass
class StopRequest:
    success: bool
    reason: str
    source: str = "runtime"


class StopSwitch:
    """The one thing actors may do to the run itself: ask it to end after this instant."""

    __slots__ = ("request",)

    def __init__(self) -> None:
        self.request: StopRequest | None = None

    def pull(self, success: bool, reason: str, source: str) -> None:
        if self.request is None:
            log.info("stop_requested", success=success, reason=reason, source=source)
            self.request = StopRequest(success, reason, source)


class ClockView:
    """Read-only sim time of a SimClock (actors cannot advance or pace it)."""

    __slots__ = ("_clock",)

    def __init__(self, clock: SimClock) -> None:
        self._clock = clock

    @property
    def now(self) -> float:
        return self._clock.now

    @property
    def paced(self) -> bool:
        """True when sim time is paced to wall time (a ``--speed`` was given)."""
        return self._clock.speed is not None


class ActorContext:
    """What an actor's hooks receive, and nothing else: its blackboard client (built from the
    actor's declared ``reads``/``writes``), sim time, an RNG, a logger, and a stop request.

    There is no handle on the runtime, on other actors or on the raw store: the client is
    the only way to the blackboard, and it checks every read and write.
    """

    __slots__ = ("_clock", "_stop", "bb", "dt", "log", "name", "rng", "ticks_elapsed")

    def __init__(
        self,
        name: str,
        client: Client,
        rng: np.random.Generator,
        clock: ClockView,
        stop: StopSwitch,
    ):
        self.name = name
        self.bb = client
        self.rng = rng
        self.log = structlog.get_logger(f"robocog.{name}").bind(actor=name)
        self.dt = 0.0  # sim seconds since this actor's previous step
        self.ticks_elapsed = 0  # clock ticks (physics periods) since this actor's previous step
        self._clock = clock
        self._stop = stop

    @property
    def now(self) -> float:
        """Sim time, seconds."""
        return self._clock.now

    @property
    def paced(self) -> bool:
        """True when sim time is paced to wall time (``--speed`` given), False at max speed.

        Wall-clock caps (e.g. on a search) are allowed only when paced: at max speed a run
        must not depend on the machine's load.
        """
        return bool(getattr(self._clock, "paced", False))  # stand-in clocks of tests: max

    def request_stop(self, success: bool, reason: str) -> None:
        """Ask the runtime to end the run after the current instant."""
        self._stop.pull(success, reason, self.name)


class Actor:
    """Base class: set ``name``, ``rate_hz``, and the keys it reads and writes.

    ``reads`` and ``writes`` are class-level data: exact keys or ``"prefix/*"`` patterns.
    The runtime builds the actor's blackboard client from them; a read or write of anything
    else raises. Reading ``truth/...`` additionally needs the run to grant the actor
    ``READ_TRUTH`` (only the evaluator and recorders are granted it). The step order
    within one instant comes from the actor's ``stage`` (see ``robocog.keys``).
    """

    name: str = "actor"
    rate_hz: float = 10.0
    stage: str | None = None  # a stage of robocog.keys.PIPELINE; None: from ``priority``
    priority: int = 50  # only for actors without a stage (older code): see legacy_stage()
    writes: Sequence[str] = ()
    reads: Sequence[str] = ()

    def setup(self, ctx: ActorContext) -> None | Awaitable[None]:
        return None

    def step(self, ctx: ActorContext) -> None | Awaitable[None]:
        return None

    def teardown(self, ctx: ActorContext) -> None | Awaitable[None]:
        return None


@dataclass
class ActorStats:
    """Running statistics of one actor; step times are wall-clock milliseconds."""

    ticks: int = 0
    restarts: int = 0
    overruns: int = 0
    first_step_time: float | None = None
    last_step_time: float | None = None
    last_error: str | None = None
    step_ms: Quantiles = field(default_factory=Quantiles)  # constant memory
    setup_ms: float = 0.0  # wall time in ``setup`` (restarts included)

    def summary(self, period_ticks_hz: float) -> dict[str, Any]:
        samples = self.step_ms
        span = (self.last_step_time or 0.0) - (self.first_step_time or 0.0)
        rate = (self.ticks - 1) / span if span > 0 and self.ticks > 1 else 0.0
        return {
            "ticks": self.ticks,
            "rate_hz": round(rate, 3),
            "target_hz": round(period_ticks_hz, 3),
            "step_ms_p50": round(samples.percentile(50), 4) if samples else 0.0,
            "step_ms_p99": round(samples.percentile(99), 4) if samples else 0.0,
            "step_ms_mean": round(samples.mean, 4) if samples else 0.0,
            "step_ms_max": round(samples.max, 4) if samples else 0.0,
            "overruns": self.overruns,
            "setup_ms": round(self.setup_ms, 3),
            "restarts": self.restarts,
            "last_error": self.last_error,
        }


class SimClock:
    """Integer-tick simulation clock with optional pacing to wall time.

    ``speed`` is None for as fast as possible, else the ratio of sim time to wall time
    (1.0 = real time, 2.0 = twice as fast).
    """

    def __init__(self, tick_hz: float, speed: float | None = None):
        if tick_hz <= 0:
            raise ValueError("tick_hz must be positive")
        if speed is not None and speed <= 0:
            raise ValueError("speed must be positive or None")
        self.tick_hz = float(tick_hz)
        self.speed = speed
        self.tick = 0
        self._wall_start: float | None = None
        self._tick_start = 0

    @property
    def now(self) -> float:
        return self.tick / self.tick_hz

    def period_ticks(self, rate_hz: float) -> int:
        return max(1, round(self.tick_hz / rate_hz))

    def restart_pacing(self) -> None:
        """Re-anchor wall-time pacing at the current tick (after a pause)."""
        self._wall_start = None

    async def advance_to(self, tick: int) -> None:
        """Move to ``tick``; in paced mode sleep until wall time catches up with it."""
        if self.speed is not None:
            wall = time.perf_counter()
            if self._wall_start is None:
                self._wall_start, self._tick_start = wall, self.tick
            target = self._wall_start + (tick - self._tick_start) / self.tick_hz / self.speed
            if target > wall:
                await asyncio.sleep(target - wall)
        self.tick = tick


@dataclass
class RunResult:
    success: bool
    reason: str
    sim_time_s: float
    wall_time_s: float
    stats: dict[str, dict[str, Any]]


@dataclass
class _Slot:
    actor: Actor
    ctx: ActorContext
    period: int
    next_tick: int = 0
    last_tick: int | None = None
    needs_setup: bool = True
    backoff_ticks: int = 0
    crash_ticks: list[int] = field(default_factory=list)  # injected crashes, pending
    go: asyncio.Event = field(default_factory=asyncio.Event)
    done: asyncio.Event = field(default_factory=asyncio.Event)
    stats: ActorStats = field(default_factory=ActorStats)


class Runtime:
    """Runs actors on a SimClock under a supervisor until a stop is requested or time is up."""

    def __init__(
        self,
        bb: Blackboard,
        actors: Iterable[Actor],
        clock: SimClock,
        *,
        seed: int = 0,
        max_restarts: int = 5,
        backoff_s: float = 0.1,
        stats_period_s: float = 1.0,
        progress: Callable[[Runtime], None] | None = None,
        progress_period_s: float = 1.0,
        grants: Mapping[str, Iterable[str]] | None = None,
        after_instant: Sequence[Callable[[], None]] = (),
    ):
        self.bb = bb
        self.clock = clock
        self.seed = seed
        self.max_restarts = max_restarts
        self.backoff_s = backoff_s
        self.stats_period_s = stats_period_s
        self._progress = progress
        self._progress_period_s = progress_period_s
        self._client = bb.client("runtime", writes=("stats/actors", "runtime/*"))
        self._switch = StopSwitch()
        self._clock_view = ClockView(clock)
        self._grants = {name: frozenset(caps) for name, caps in (grants or {}).items()}
        self._after_instant = tuple(after_instant)
        self._crashed = False
        self.paused = False
        self._slots: list[_Slot] = []
        names: set[str] = set()
        for actor in sorted(actors, key=step_key):
            if actor.name in names:
                raise ValueError(f"two actors are named {actor.name!r}")
            names.add(actor.name)
            client = self._client_for(actor)
            ctx = ActorContext(
                actor.name, client, actor_rng(seed, actor.name), self._clock_view, self._switch
            )
            self._slots.append(_Slot(actor, ctx, clock.period_ticks(actor.rate_hz)))

    def _client_for(self, actor: Actor) -> Client:
        """The actor's client from its class-level declarations; truth needs a grant."""
        reads = tuple(actor.reads)
        restricted = [p for p in reads if p.startswith(RESTRICTED_PREFIX) or
                      RESTRICTED_PREFIX.startswith(p.removesuffix("*"))]
        if restricted and READ_TRUTH not in self._grants.get(actor.name, frozenset()):
            raise AccessError(
                f"actor {actor.name!r} declares reads of {restricted} but the run does not "
                f"grant it {READ_TRUTH!r} (only evaluation actors are)"
            )
        return self.bb.client(actor.name, writes=actor.writes, reads=reads)

    @property
    def now(self) -> float:
        return self.clock.now

    @property
    def _stop(self) -> StopRequest | None:
        return self._switch.request

    def actor_names(self) -> list[str]:
        """The actors in step order."""
        return [slot.actor.name for slot in self._slots]

    def inject_crash(self, name: str, at_s: float) -> None:
        """Make actor ``name`` raise in its first step at or after sim time ``at_s``."""
        for slot in self._slots:
            if slot.actor.name == name:
                slot.crash_ticks.append(round(at_s * self.clock.tick_hz))
                slot.crash_ticks.sort()
                return
        known = ", ".join(sorted(slot.actor.name for slot in self._slots))
        raise KeyError(f"no actor named {name!r} in this run (actors: {known})")

    def request_stop(self, success: bool, reason: str, source: str = "runtime") -> None:
        self._switch.pull(success, reason, source)

    def stats(self) -> dict[str, dict[str, Any]]:
        return {
            slot.actor.name: slot.stats.summary(self.clock.tick_hz / slot.period)
            for slot in self._slots
        }

    async def run(self, duration_s: float) -> RunResult:
        """Run until an actor requests a stop, an actor exhausts its restarts, or time is up."""
        wall_start = time.perf_counter()
        end_tick = round(duration_s * self.clock.tick_hz)
        next_stats_tick = 0
        stats_period = max(1, round(self.stats_period_s * self.clock.tick_hz))
        next_progress_wall = wall_start + self._progress_period_s
        async with asyncio.TaskGroup() as group:
            for slot in self._slots:
                group.create_task(self._actor_task(slot), name=f"actor:{slot.actor.name}")
            try:
                while self._stop is None:
                    tick = min(slot.next_tick for slot in self._slots)
                    if tick > end_tick:
                        self.request_stop(False, f"time limit of {duration_s:g} s reached")
                        break
                    await self.clock.advance_to(tick)
                    self.bb.set_time(self.clock.now)
                    for slot in self._slots:
                        if slot.next_tick == tick:
                            await self._step_once(slot, tick)
                            if self._crashed:
                                break
                    if tick >= next_stats_tick:
                        self._client.set("stats/actors", self.stats())
                        next_stats_tick = tick + stats_period
                    if self._progress is not None and time.perf_counter() >= next_progress_wall:
                        self._progress(self)
                        next_progress_wall = time.perf_counter() + self._progress_period_s
                    self._run_after_instant()
                    while self.paused and self._stop is None:
                        await asyncio.sleep(0.05)
                        self._run_after_instant()
                        self.clock.restart_pacing()
            finally:
                for slot in self._slots:
                    slot.next_tick = -1
                    slot.go.set()  # release the tasks so they run teardown and exit
        self._client.set("stats/actors", self.stats())
        assert self._stop is not None
        return RunResult(
            success=self._stop.success,
            reason=self._stop.reason,
            sim_time_s=self.clock.now,
            wall_time_s=time.perf_counter() - wall_start,
            stats=self.stats(),
        )

    def _run_after_instant(self) -> None:
        """The ``after_instant`` hooks (the web bridge): short, synchronous, never fatal."""
        for hook in self._after_instant:
            try:
                hook()
            except Exception as exc:  # noqa: BLE001 - a hook must not end the run
                log.error("after_instant_failed", hook=getattr(hook, "__qualname__", "?"),
                          error=f"{type(exc).__name__}: {exc}")

    async def _step_once(self, slot: _Slot, tick: int) -> None:
        slot.done.clear()
        slot.go.set()
        await slot.done.wait()
        slot.next_tick = tick + (slot.backoff_ticks or slot.period)
        slot.backoff_ticks = 0

    async def _actor_task(self, slot: _Slot) -> None:
        actor, ctx = slot.actor, slot.ctx
        try:
            while True:
                await slot.go.wait()
                slot.go.clear()
                if slot.next_tick < 0:
                    return
                tick = self.clock.tick
                try:
                    if slot.needs_setup:
                        began = time.perf_counter()
                        try:
                            await _call(actor.setup, ctx)
                        finally:
                            slot.stats.setup_ms += (time.perf_counter() - began) * 1e3
                        slot.needs_setup = False
                        if slot.stats.restarts:
                            self._client.post(
                                "actor_restarted",
                                {"actor": actor.name, "restarts": slot.stats.restarts},
                            )
                    if slot.crash_ticks and tick >= slot.crash_ticks[0]:
                        at = slot.crash_ticks.pop(0) / self.clock.tick_hz
                        raise InjectedCrash(f"injected actor_crash (at {at:g} s)")
                    ctx.ticks_elapsed = tick - slot.last_tick if slot.last_tick is not None else 0
                    ctx.dt = ctx.ticks_elapsed / self.clock.tick_hz
                    started = time.perf_counter()
                    await _call(actor.step, ctx)
                    self._record(slot, tick, time.perf_counter() - started)
                except asyncio.CancelledError:
                    raise
                except Exception as exc:  # the supervisor's job
                    await self._on_crash(slot, tick, exc)
                finally:
                    slot.done.set()
        finally:
            await asyncio.shield(_safe_teardown(actor, ctx))

    def _record(self, slot: _Slot, tick: int, seconds: float) -> None:
        stats = slot.stats
        stats.ticks += 1
        stats.step_ms.append(seconds * 1000.0)
        if seconds > slot.period / self.clock.tick_hz:
            stats.overruns += 1
        now = tick / self.clock.tick_hz
        if stats.first_step_time is None:
            stats.first_step_time = now
        stats.last_step_time = now
        slot.last_tick = tick

    async def _on_crash(self, slot: _Slot, tick: int, exc: Exception) -> None:
        actor, ctx, stats = slot.actor, slot.ctx, slot.stats
        stats.restarts += 1
        stats.last_error = f"{type(exc).__name__}: {exc}"
        ctx.log.error("actor_failed", error=stats.last_error, restarts=stats.restarts, exc_info=exc)
        self._client.post(
            "actor_failed",
            {"actor": actor.name, "error": stats.last_error, "restarts": stats.restarts},
        )
        await _safe_teardown(actor, ctx)
        slot.needs_setup = True
        slot.last_tick = None
        if stats.restarts > self.max_restarts:
            self._crashed = True
            self.request_stop(
                False,
                f"actor {actor.name!r} crashed {stats.restarts} times; last error: "
                f"{stats.last_error}",
            )
            return
        backoff = self.backoff_s * 2 ** (stats.restarts - 1)
        slot.backoff_ticks = max(1, round(backoff * self.clock.tick_hz))


def legacy_stage(priority: int) -> str:
    """The stage of an actor that sets only the old ``priority`` (0 driver ... 90 evaluator)."""
    for bound, stage in ((10, SENSORS), (20, MISSION), (25, ESTIMATION), (30, PLANNING),
                         (40, CONTROL)):
        if priority < bound:
            return stage
    return EVALUATION


def step_key(actor: Actor) -> tuple[int, int]:
    """Where ``actor`` steps within one instant (robocog.keys.PIPELINE)."""
    stage = getattr(actor, "stage", None)  # duck-typed actors (tests) may not subclass Actor
    return step_rank(actor.name, stage or legacy_stage(getattr(actor, "priority", 50)))


async def _call(hook: Callable[[ActorContext], Any], ctx: ActorContext) -> None:
    result = hook(ctx)
    if inspect.isawaitable(result):
        await result


async def _safe_teardown(actor: Actor, ctx: ActorContext) -> None:
    try:
        await _call(actor.teardown, ctx)
    except Exception as exc:  # teardown errors are reported, not raised
        ctx.log.error("teardown_failed", error=f"{type(exc).__name__}: {exc}", exc_info=exc)
