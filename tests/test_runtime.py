"""The actor runtime: lockstep rates, ordering, supervision, pacing."""

from __future__ import annotations

import time

import pytest

from actors.runtime import Actor, ActorContext, Runtime, SimClock
from blackboard import Blackboard


class Counter(Actor):
    def __init__(self, name: str, rate_hz: float, priority: int = 50, log: list | None = None):
        self.name, self.rate_hz, self.priority = name, rate_hz, priority
        self.writes = (f"{name}/*",)
        self.times: list[float] = []
        self.log = log

    def step(self, ctx: ActorContext) -> None:
        self.times.append(ctx.now)
        ctx.bb.set(f"{self.name}/count", len(self.times))
        if self.log is not None:
            self.log.append((ctx.now, self.name))


class StopAt(Actor):
    name, rate_hz = "stopper", 100.0

    def __init__(self, at: float):
        self.at = at

    def step(self, ctx: ActorContext) -> None:
        if ctx.now >= self.at:
            ctx.request_stop(True, "done")


class Crasher(Actor):
    name, rate_hz = "crasher", 10.0

    def __init__(self, crashes: int):
        self.crashes = crashes
        self.setups = 0
        self.teardowns = 0
        self.steps = 0

    def setup(self, ctx: ActorContext) -> None:
        self.setups += 1

    def step(self, ctx: ActorContext) -> None:
        self.steps += 1
        if self.crashes > 0:
            self.crashes -= 1
            raise RuntimeError("boom")

    def teardown(self, ctx: ActorContext) -> None:
        self.teardowns += 1


async def run(actors: list[Actor], seconds: float, **kwargs) -> tuple[Runtime, object]:
    bb = Blackboard()
    runtime = Runtime(bb, actors, SimClock(240.0, kwargs.pop("speed", None)), **kwargs)
    result = await runtime.run(seconds)
    return runtime, result


async def test_actors_step_at_their_rates_in_sim_time() -> None:
    fast, slow = Counter("fast", 60.0), Counter("slow", 10.0)
    runtime, result = await run([fast, slow, StopAt(2.0)], 5.0)
    assert result.success
    assert len(fast.times) == pytest.approx(121, abs=1)
    assert len(slow.times) == pytest.approx(21, abs=1)
    assert fast.times[1] - fast.times[0] == pytest.approx(1 / 60)
    assert runtime.stats()["slow"]["rate_hz"] == pytest.approx(10.0, rel=1e-6)


async def test_actors_due_at_the_same_instant_step_in_priority_order() -> None:
    order: list[tuple[float, str]] = []
    actors = [Counter("late", 10.0, 90, order), Counter("early", 10.0, 0, order), StopAt(0.5)]
    await run(actors, 1.0)
    at_zero = [name for t, name in order if t == 0.0]
    assert at_zero == ["early", "late"]


async def test_the_run_fails_when_the_time_limit_is_reached() -> None:
    _, result = await run([Counter("a", 10.0)], 1.0)
    assert not result.success
    assert "time limit" in result.reason
    assert result.sim_time_s == pytest.approx(1.0, abs=0.1)


async def test_a_crashing_actor_is_restarted_and_reported() -> None:
    crasher = Crasher(crashes=2)
    bb = Blackboard()
    failures = bb.queue(["actor_failed"])
    runtime = Runtime(bb, [crasher, StopAt(3.0)], SimClock(240.0), backoff_s=0.1)
    result = await runtime.run(5.0)
    assert result.success
    events = failures.drain()
    assert [e.data["restarts"] for e in events] == [1, 2]
    assert events[0].data["actor"] == "crasher" and "boom" in events[0].data["error"]
    assert crasher.setups == 3
    assert runtime.stats()["crasher"]["restarts"] == 2
    assert crasher.steps > 10


async def test_repeated_crashes_end_the_run_with_a_failure_naming_the_actor() -> None:
    crasher = Crasher(crashes=100)
    _, result = await run([crasher, StopAt(100.0)], 200.0, max_restarts=3, backoff_s=0.01)
    assert not result.success
    assert "crasher" in result.reason and "boom" in result.reason
    assert crasher.teardowns >= 4


async def test_teardown_runs_once_at_the_end_of_the_run() -> None:
    crasher = Crasher(crashes=0)
    await run([crasher, StopAt(0.5)], 1.0)
    assert crasher.teardowns == 1


async def test_statistics_are_published_on_the_blackboard() -> None:
    bb = Blackboard()
    runtime = Runtime(bb, [Counter("a", 20.0), StopAt(1.5)], SimClock(240.0))
    await runtime.run(5.0)
    stats = bb.get("stats/actors")
    assert stats["a"]["ticks"] == pytest.approx(31, abs=1)
    assert set(stats["a"]) >= {"ticks", "rate_hz", "step_ms_p50", "step_ms_p99", "overruns",
                               "restarts"}


async def test_paced_mode_keeps_sim_time_with_wall_time() -> None:
    started = time.perf_counter()
    _, result = await run([Counter("a", 50.0), StopAt(0.5)], 2.0, speed=1.0)
    wall = time.perf_counter() - started
    assert result.sim_time_s == pytest.approx(0.5, abs=0.02)
    assert wall >= 0.49


async def test_two_actors_with_the_same_name_are_refused() -> None:
    with pytest.raises(ValueError, match="named 'a'"):
        Runtime(Blackboard(), [Counter("a", 1.0), Counter("a", 2.0)], SimClock(240.0))


# -- declared access and the context ---------------------------------------------------


class Peeker(Actor):
    """Reads one key each step; ``reads`` says whether it declared it."""

    name, rate_hz = "peeker", 10.0

    def __init__(self, key: str, reads: tuple[str, ...]) -> None:
        self.key, self.reads = key, reads
        self.seen: list[object] = []

    def step(self, ctx: ActorContext) -> None:
        self.seen.append(ctx.bb.get(self.key, None))


async def test_an_actor_reading_an_undeclared_key_crashes_and_is_named() -> None:
    writer = Counter("fast", 60.0)
    peeker = Peeker("fast/count", reads=())
    runtime, result = await run([writer, peeker], 5.0, max_restarts=1, backoff_s=0.01)
    assert not result.success
    assert "peeker" in result.reason and "AccessError" in result.reason
    assert "fast/count" in result.reason
    assert peeker.seen == []


async def test_an_actor_reading_a_declared_key_reads_it() -> None:
    peeker = Peeker("fast/count", reads=("fast/*",))
    runtime, result = await run([Counter("fast", 60.0), peeker, StopAt(1.0)], 5.0)
    assert result.success and peeker.seen[-1] is not None
    assert runtime.bb.readers_of("fast/") == {"peeker"}


def test_reading_truth_needs_the_named_capability_granted_by_the_run() -> None:
    from actors.runtime import READ_TRUTH
    from blackboard import AccessError

    with pytest.raises(AccessError, match="read_truth"):
        Runtime(Blackboard(), [Peeker("truth/pose", reads=("truth/pose",))], SimClock(240.0))
    with pytest.raises(AccessError, match="read_truth"):  # a wildcard covers truth too
        Runtime(Blackboard(), [Peeker("truth/pose", reads=("*",))], SimClock(240.0))
    granted = Runtime(
        Blackboard(), [Peeker("truth/pose", reads=("truth/pose",))], SimClock(240.0),
        grants={"peeker": {READ_TRUTH}},
    )
    assert granted.actor_names() == ["peeker"]


def test_the_context_holds_no_runtime_no_actors_and_no_raw_store() -> None:
    peeker = Peeker("fast/count", reads=())
    runtime = Runtime(Blackboard(), [peeker], SimClock(240.0))
    ctx = runtime._slots[0].ctx
    reachable = {name: getattr(ctx, name) for name in ActorContext.__slots__}
    assert not any(isinstance(v, (Runtime, Blackboard, Actor)) for v in reachable.values())
    assert not hasattr(ctx, "__dict__")  # nothing can be hung on it either
    assert set(ActorContext.__slots__) == {
        "_clock", "_stop", "bb", "dt", "log", "name", "rng", "ticks_elapsed"
    }
