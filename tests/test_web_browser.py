"""End to end: the smoke scenario runs at real time with ``--http``; headless Chromium
(Debian's, driven by Playwright) opens the page, sees the robot, and a click on the map
posts a goal at the clicked world coordinates. A screenshot lands in tests/artifacts/.

Skipped, with the reason, only when /usr/bin/chromium or the playwright package is missing.
"""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robocog.app import RunOptions, run_scenario
from actors.runtime import Actor, ActorContext
from robocog.scenario import bundled_scenarios_dir

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
TOKEN = "browser-test-token-0123456789"
GOAL = (3.0, 2.5)  # metres, world: free floor in the smoke room

if not CHROMIUM.exists():
    pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium)", allow_module_level=True)
async_api = pytest.importorskip("playwright.async_api", reason="the playwright package is missing")


class Probe(Actor):
    """Holds the run's blackboard for the test's eyes, and ends the run when told to."""

    name = "probe"
    rate_hz = 10.0
    priority = 95
    reads = ("belief/pose", "controller/state")

    def __init__(self) -> None:
        self.bb: Any = None
        self.events: list[Any] = []
        self.stop = False

    @property
    def goals(self) -> list[Any]:
        return [event for event in self.events if event.type == "goal"]

    def answer_to(self, goal: Any) -> Any:
        """The planner's first answer to ``goal`` (its events carry ``goal_id``), or None."""
        return next((e for e in self.events if e.data.get("goal_id") == goal.id), None)

    def setup(self, ctx: ActorContext) -> None:
        if self.bb is None:
            self.bb = ctx.bb
            ctx.bb.subscribe(None, self.events.append)

    def step(self, ctx: ActorContext) -> None:
        if self.stop:
            ctx.request_stop(True, "browser test over")


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


async def wait_for(predicate: Any, timeout: float, what: str) -> Any:
    async with asyncio.timeout(timeout):
        while not (value := predicate()):
            await asyncio.sleep(0.05)
    assert value, what
    return value


SAMPLE_ROBOT_PIXELS = """() => {
  const rc = window.robocog, canvas = document.getElementById("map");
  const [cx, cy] = rc.state.drawn.robot, yaw = rc.state.frame.belief.pose[2];
  const r = 0.6 * rc.state.radius * rc.view.scale, d = rc.view.dpr;
  const g = canvas.getContext("2d");
  return [Math.PI / 2, Math.PI, -Math.PI / 2].map((turn) => {
    const x = cx + r * Math.cos(yaw + turn), y = cy - r * Math.sin(yaw + turn);
    return Array.from(g.getImageData(Math.round(x * d), Math.round(y * d), 1, 1).data.slice(0, 3));
  });
}"""


async def test_the_page_shows_the_robot_and_a_click_on_the_map_posts_a_goal() -> None:
    port = free_port()
    probe = Probe()
    options = RunOptions(speed=1.0, http=("127.0.0.1", port), token=TOKEN, extra_actors=[probe])
    run = asyncio.create_task(run_scenario(bundled_scenarios_dir() / "web_demo.toml", options))
    dialogs: list[str] = []
    try:
        await wait_for(lambda: probe.bb is not None or run.done(), 30.0, "the run started")
        assert not run.done(), run.exception()
        async with async_api.async_playwright() as playwright:
            browser = await playwright.chromium.launch(
                executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
            )
            page = await browser.new_page(viewport={"width": 1400, "height": 860})

            async def give_token(dialog: Any) -> None:
                dialogs.append(dialog.message)
                await dialog.accept(TOKEN)

            page.on("dialog", give_token)
            await page.goto(f"http://127.0.0.1:{port}/")
            await page.wait_for_function(  # a function, not a string: the page's CSP forbids eval
                "() => window.robocog && robocog.state.frame && robocog.state.drawn.robot",
                timeout=10_000,
            )
            # the canvas shows the robot: its disc is painted in the robot's colour
            pixels = await page.evaluate(SAMPLE_ROBOT_PIXELS)
            robot_rgb = (0x25, 0x63, 0xEB)
            painted = [p for p in pixels if all(abs(a - b) < 40 for a, b in zip(p, robot_rgb))]
            assert len(painted) >= 2, f"robot disc pixels {pixels}, expected about {robot_rgb}"

            # a click on the map at GOAL's pixel posts a goal event at GOAL
            view = await page.evaluate("({...window.robocog.view})")
            box = await page.locator("#map").bounding_box()
            assert box is not None
            x = box["x"] + view["ox"] + view["scale"] * GOAL[0]
            y = box["y"] + view["oy"] - view["scale"] * GOAL[1]
            await page.mouse.click(x, y)
            goal = await wait_for(lambda: probe.goals and probe.goals[0], 5.0, "a goal posted")
            assert goal.source == "web"
            assert abs(goal.data["x"] - GOAL[0]) < 0.1 and abs(goal.data["y"] - GOAL[1]) < 0.1
            assert len(dialogs) == 1, dialogs  # the page asked for the token once
            # the planner took the goal and planned a path to it
            answer = await wait_for(lambda: probe.answer_to(goal), 5.0, "the planner answered")
            assert answer.type == "path_planned", dict(answer.data)
            # and the robot starts moving there
            def gap() -> float:
                pose = probe.bb.get("belief/pose").pose
                return float(np.hypot(pose[0] - GOAL[0], pose[1] - GOAL[1]))

            start_gap = gap()
            await wait_for(lambda: probe.bb.get("controller/state") == "following", 10.0,
                           "the controller following the path")
            await wait_for(lambda: gap() < start_gap - 0.3, 15.0, "the robot closing on the goal")

            await page.mouse.click(x + 40, y)  # a second goal: no second token prompt
            await wait_for(lambda: len(probe.goals) == 2, 5.0, "a second goal posted")
            assert len(dialogs) == 1
            await page.wait_for_timeout(600)
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            await page.screenshot(path=str(ARTIFACTS / "web_page.png"))
            await browser.close()
    finally:
        probe.stop = True
        output = await asyncio.wait_for(run, 30.0)
    assert all(actor["restarts"] == 0 for actor in output.report["actors"].values())
