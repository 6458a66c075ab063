"""OMPL side by side with our roadmap: the same map, pairs and collision checker.

``python -m robocog bench planning`` prints these columns when the optional ``ompl`` package
(the ``peers`` extra) is importable. Two peers, both followed by OMPL's own path simplification
(``PathSimplifier.simplifyMax``):

- **OMPL PRM, reusing its roadmap**: one ``og.PRM`` is grown to the benchmark's node count
  once (untimed, like our PRM build), then every query only clears the previous query and
  solves on the kept roadmap (PRM may add a few states while it connects start and goal).
- **OMPL RRT-Connect**: a fresh search per pair.

The collision checker is :class:`robocog.navigation.freespace.MapCollision`, called from
OMPL's Python callbacks: the state validity checker asks ``points_free`` and a Python
``MotionValidator`` asks ``edges_free`` (the exact swept-disc test our planner uses), so the
comparison measures planners, not checkers. Calls from C++ into Python cost a few
microseconds each, which OMPL pays and our vectorised calls do not: that is part of what
the ratios show for a Python robot. OMPL's RNG is seeded, and its searches are bounded by
``solve_s`` wall seconds (OMPL's planners have no iteration bound in its Python API): these
columns are a benchmark, not part of any deterministic run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robocog.geometry import Array, Points2
from robocog.navigation.freespace import MapCollision


def ompl_available() -> bool:
    """Whether the optional ``ompl`` package can be imported."""
    try:
        import ompl.base  # noqa: F401
        import ompl.geometric  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass
class PeerResult:
    """One peer's numbers: query times (s), length / shortest ratios, failures."""

    name: str
    times: list[float] = field(default_factory=list)
    ratios: list[float] = field(default_factory=list)
    failures: int = 0
    roadmap_nodes: int = 0
    build_s: float = 0.0


def run_ompl_peers(
    collision: MapCollision,
    starts: Points2,
    goals: Points2,
    shortest: Array,
    nodes: int,
    seed: int = 0,
    solve_s: float = 2.0,
    build_cap_s: float = 120.0,
) -> list[PeerResult]:
    """OMPL PRM (roadmap of ``nodes`` milestones, reused) and RRT-Connect on the pairs."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_WARN)
    ou.RNG.setSeed(seed + 11)
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    for axis in range(2):
        bounds.setLow(axis, float(collision.bounds[axis]))
        bounds.setHigh(axis, float(collision.bounds[axis + 2]))
    space.setBounds(bounds)
    info = ob.SpaceInformation(space)

    def valid(state: Any) -> bool:
        return bool(collision.points_free(np.array([state[0], state[1]]))[0])

    class SweptDisc(ob.MotionValidator):  # type: ignore[misc]
        """OMPL motion check = MapCollision.edges_free, the planner's own swept test."""

        def checkMotion(self, a: Any, b: Any, *rest: Any) -> bool:  # noqa: N802 - OMPL's name
            return bool(
                collision.edges_free(np.array([a[0], a[1]]), np.array([b[0], b[1]]))[0]
            )

    info.setStateValidityChecker(valid)
    validator = SweptDisc(info)
    info.setMotionValidator(validator)
    info.setup()
    simplifier = og.PathSimplifier(info)

    prm_result = PeerResult("OMPL PRM")
    problem = ob.ProblemDefinition(info)
    prm = og.PRM(info)
    prm.setProblemDefinition(problem)
    prm.setup()
    began = time.perf_counter()
    deadline = began + build_cap_s
    grown = ob.PlannerTerminationCondition(
        lambda: prm.milestoneCount() >= nodes or time.perf_counter() > deadline
    )
    prm.constructRoadmap(grown)
    prm_result.build_s = time.perf_counter() - began
    prm_result.roadmap_nodes = int(prm.milestoneCount())

    def query(planner: Any, problem: Any, result: PeerResult, reuse: bool) -> None:
        for start, goal, best in zip(starts, goals, shortest, strict=True):
            a, b = space.allocState(), space.allocState()
            a[0], a[1] = float(start[0]), float(start[1])
            b[0], b[1] = float(goal[0]), float(goal[1])
            problem.clearSolutionPaths()
            problem.clearStartStates()
            problem.clearGoal()
            problem.setStartAndGoalStates(a, b)
            if reuse:
                planner.clearQuery()
            else:
                planner.clear()
            planner.setProblemDefinition(problem)
            began = time.perf_counter()
            solved = planner.solve(solve_s)
            exact = bool(solved) and problem.hasExactSolution()
            if exact:
                path = problem.getSolutionPath()
                simplifier.simplifyMax(path)
                length = float(path.length())
            elapsed = time.perf_counter() - began
            if not exact:
                result.failures += 1
                continue
            result.times.append(elapsed)
            if np.isfinite(best):
                result.ratios.append(length / float(best))

    query(prm, problem, prm_result, reuse=True)

    rrt_result = PeerResult("OMPL RRTConnect")
    rrt_problem = ob.ProblemDefinition(info)
    rrt = og.RRTConnect(info)
    rrt.setProblemDefinition(rrt_problem)
    rrt.setup()
    query(rrt, rrt_problem, rrt_result, reuse=False)
    return [prm_result, rrt_result]
