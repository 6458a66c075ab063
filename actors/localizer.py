"""The `localizer` actor: the robot's belief of where it is, from odometry (and later the laser).

It never reads ground truth; the blackboard would refuse it (``truth/`` is restricted and
this actor declares no such read). The belief is the world -> base_link transform of the
InnerModel (``tf/base_link``) plus ``belief/pose`` with its covariance.

Dead reckoning: the increment between successive ``odom/pose`` values is composed onto
the belief, and the covariance grows with the distance and angle travelled, using the
same slip model the odometry is specified with.
"""

from __future__ import annotations

import numpy as np

from actors.runtime import Actor, ActorContext
from robocog.geometry import compose2, pose2_to_matrix, relative2
from robocog.messages import PoseEstimate, frozen_array
from robocog.scenario import Scenario


class LocalizerActor(Actor):
    name = "localizer"
    priority = 20
    rate_hz = 20.0
    writes = ("belief/*", "tf/base_link")

    def __init__(self, scenario: Scenario):
        self.initial = np.asarray(scenario.robot.initial_belief, dtype=float)
        self.noise = scenario.robot.odometry_noise
        self.pose = self.initial.copy()
        self.cov = np.diag([0.01**2, 0.01**2, 0.01**2])
        self._last_odom: np.ndarray | None = None

    def setup(self, ctx: ActorContext) -> None:
        self._last_odom = None
        self._write(ctx)

    def step(self, ctx: ActorContext) -> None:
        odom = ctx.bb.get("odom/pose", None)
        if odom is None:
            return
        if self._last_odom is not None:
            self.predict(relative2(self._last_odom, odom))
        self._last_odom = np.array(odom)
        self._write(ctx)

    def predict(self, delta: np.ndarray) -> None:
        """Compose a robot-frame increment (dx, dy, dyaw) and grow the covariance."""
        distance = float(np.hypot(delta[0], delta[1]))
        turn = abs(float(delta[2]))
        c, s = np.cos(self.pose[2]), np.sin(self.pose[2])
        jacobian_pose = np.array(
            [[1.0, 0.0, -s * delta[0] - c * delta[1]], [0.0, 1.0, c * delta[0] - s * delta[1]],
             [0.0, 0.0, 1.0]]
        )
        jacobian_delta = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        sigma_t = self.noise.translation_per_m * distance + 1e-4
        sigma_r = self.noise.rotation_per_rad * turn + self.noise.rotation_per_m * distance + 1e-4
        motion_cov = np.diag([sigma_t**2, sigma_t**2, sigma_r**2])
        self.cov = jacobian_pose @ self.cov @ jacobian_pose.T + (
            jacobian_delta @ motion_cov @ jacobian_delta.T
        )
        self.pose = compose2(self.pose, delta)

    def _write(self, ctx: ActorContext) -> None:
        ctx.bb.update(
            {
                "belief/pose": PoseEstimate(ctx.now, frozen_array(self.pose), frozen_array(self.cov)),
                "tf/base_link": frozen_array(pose2_to_matrix(self.pose)),
            }
        )
