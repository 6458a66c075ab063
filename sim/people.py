"""The simulated world's people: walking cylinders that go back and forth along their
paths and wait politely when their next step would touch the robot.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pybullet as pb
from numpy.typing import NDArray


from sim.scene import (
    PERSON_COLOUR,
    PERSON_MARGIN,
    _Person,
)

Array = NDArray[np.float64]


class PeopleMixin:
    """Part of :class:`sim.world.SimWorld` (a mixin: it uses the world's pybullet client
    and bodies)."""

    def _build_people(self) -> None:
        for index, spec in enumerate(self.scenario.world.people):
            collision = self._call(
                pb.createCollisionShape, pb.GEOM_CYLINDER, radius=spec.radius, height=spec.height
            )
            visual = self._call(
                pb.createVisualShape,
                pb.GEOM_CYLINDER,
                radius=spec.radius,
                length=spec.height,
                rgbaColor=list(PERSON_COLOUR),
            )
            path = [(float(x), float(y)) for x, y in spec.path]
            cumulative = [0.0]
            for (x1, y1), (x2, y2) in itertools.pairwise(path):
                cumulative.append(cumulative[-1] + math.hypot(x2 - x1, y2 - y1))
            body = self._add_static(
                f"person_{index}", collision, visual, (*path[0], 0.5 * spec.height)
            )
            self._people.append(_Person(body, spec, path, cumulative))

    def _walk_people(self, robot_xy: Array) -> None:
        """Advance each person one physics step along its path, back and forth.

        Polite: a person whose step would end within (its radius + robot.radius +
        PERSON_MARGIN) of the robot's centre, and closer than it is now, waits instead;
        stepping away from the robot is always allowed, so nobody is stuck for good.
        At either end of the path a person turns round after ``pause_s`` seconds.
        """
        keep = self.robot_spec.radius + PERSON_MARGIN
        robot_x, robot_y = float(robot_xy[0]), float(robot_xy[1])
        for person in self._people:
            if person.pause_left > 0.0:
                person.pause_left -= self.physics_dt
                continue
            s_next = person.s + person.direction * person.spec.speed * self.physics_dt
            at_end = s_next >= person.length or s_next <= 0.0
            s_next = min(max(s_next, 0.0), person.length)
            here, there = person.point_at(person.s), person.point_at(s_next)
            gap_now = math.hypot(here[0] - robot_x, here[1] - robot_y)
            gap_next = math.hypot(there[0] - robot_x, there[1] - robot_y)
            limit = keep + person.spec.radius
            person.waiting = gap_next < limit and gap_next <= gap_now
            if person.waiting:
                continue
            person.s = s_next
            self._call(
                pb.resetBasePositionAndOrientation,
                person.body,
                [there[0], there[1], 0.5 * person.spec.height],
                [0.0, 0.0, 0.0, 1.0],
            )
            if at_end:
                person.direction = -person.direction
                person.pause_left = person.spec.pause_s

    def people_positions(self) -> Array:
        """(N, 2) true positions of the people, metres, world, in scenario order."""
        if not self._people:
            return np.zeros((0, 2))
        return np.array([person.point_at(person.s) for person in self._people])

    def people_waiting(self) -> list[bool]:
        """Whether each person held still in the last step to keep clear of the robot."""
        return [person.waiting for person in self._people]

    # ---- contacts ---------------------------------------------------------------------
