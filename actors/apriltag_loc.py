"""The `apriltag_loc` actor (AprilLoc, paper Fig. 2): a tag-based pose, for evaluation only.

A few times per sim second it asks the driver for a head-camera image (``camera_request``
event), detects the wall tags in it (``cv2.aruco``, tag36h11) and solves the base's
planar pose from their surveyed world poses and the camera's pose in the robot (the
InnerModel's ``base_link -> camera_optical_frame``, head joints included); see
:mod:`robocog.perception.aprilloc`. The estimate goes to ``apriltag/estimate`` and nowhere else:
like the paper's, it is never fed back into the belief. The evaluator compares the belief
with it.

Timing, so that the comparison is exact: the driver renders at its step after a request,
so the request is posted one driver period before a render instant, and render instants
are chosen on a grid shared with the evaluator and the localizer (``align_hz``). At that
instant the image, the belief and the evaluator's sample are all of the same moment. The
actor therefore runs at the driver's rate; between requests a step costs one version
check.

Keys written: ``apriltag/estimate`` (:class:`PoseEstimate`, stamp = the image's),
``apriltag/status`` (counters and the last detection, for the page and the report).
Keys read: ``camera/image``, the InnerModel. Events posted: ``camera_request``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from typing import Any

import numpy as np

from actors.runtime import Actor, ActorContext
from robocog.perception.aprilloc import AprilLocConfig, TagMap, estimate_base_pose
from robocog.messages import CameraImage, PoseEstimate, frozen_array
from robocog.scenario import Knowledge
from robocog.perception.tags import detect_tags


class AprilLocActor(Actor):
    name = "apriltag_loc"
    priority = 40
    writes = ("apriltag/*",)
    reads = ("camera/image", "node/*", "tf/*")

    def __init__(self, scenario: Knowledge, align_hz: Iterable[float] = ()):
        spec = scenario.apriltag_loc
        self.spec = spec
        self.rate_hz = scenario.sim.driver_hz
        self.tick_hz = scenario.sim.physics_hz
        self.tag_map = TagMap.from_specs(scenario.tags)
        self.config = AprilLocConfig(
            max_distance_m=spec.max_distance_m,
            min_tag_pixels=spec.min_tag_pixels,
            max_reprojection_px=spec.max_reprojection_px,
        )
        self.request = {"width": spec.width, "height": spec.height, "fov_deg": spec.fov_deg}
        self._driver_ticks = _period(self.tick_hz, self.rate_hz)
        grid = math.lcm(
            self._driver_ticks,
            _period(self.tick_hz, scenario.sim.evaluator_hz),
            *(_period(self.tick_hz, hz) for hz in align_hz),
        )
        self._render_ticks = grid * max(1, round(_period(self.tick_hz, spec.rate_hz) / grid))
        self.images = 0
        self.estimates = 0
        self.detect_ms: list[float] = []
        self._image_version = 0
        self._expected_stamp: float | None = None

    def setup(self, ctx: ActorContext) -> None:
        self._image_version = ctx.bb.key_version("camera/image")
        self._expected_stamp = None

    def step(self, ctx: ActorContext) -> None:
        bb = ctx.bb
        version = bb.key_version("camera/image")
        if version != self._image_version:
            self._image_version = version
            image: CameraImage = bb.get("camera/image")
            if self._expected_stamp is not None and abs(image.stamp - self._expected_stamp) < 1e-9:
                self._process(ctx, image)
        tick = round(ctx.now * self.tick_hz)
        if (tick + self._driver_ticks) % self._render_ticks == 0:
            self._expected_stamp = (tick + self._driver_ticks) / self.tick_hz
            bb.post("camera_request", self.request)

    def _process(self, ctx: ActorContext, image: CameraImage) -> None:
        self.images += 1
        started = time.perf_counter()
        detections = detect_tags(image.rgb, np.asarray(image.K), None, self.tag_map.size_m)
        base_T_camera = np.asarray(ctx.bb.transform("base_link", "camera_optical_frame"))
        estimate = estimate_base_pose(
            detections, self.tag_map, base_T_camera, np.asarray(image.K), self.config
        )
        self.detect_ms.append(1e3 * (time.perf_counter() - started))
        status: dict[str, Any] = {
            "images": self.images,
            "estimates": self.estimates + (estimate is not None),
            "detected": sorted(d.id for d in detections),
            "stamp": image.stamp,
        }
        values: dict[str, Any] = {"apriltag/status": status}
        if estimate is not None:
            self.estimates += 1
            status.update(
                used=list(estimate.tags),
                rms_px=round(estimate.rms_px, 4),
                distance_m=round(estimate.distance_m, 4),
            )
            values["apriltag/estimate"] = PoseEstimate(
                image.stamp, frozen_array(estimate.pose), frozen_array(estimate.cov)
            )
        ctx.bb.update(values)

    def report(self) -> dict[str, Any]:
        times = np.asarray(self.detect_ms) if self.detect_ms else np.zeros(1)
        return {
            "images": self.images,
            "estimates": self.estimates,
            "render_hz": round(self.tick_hz / self._render_ticks, 4),
            "size": [self.spec.width, self.spec.height],
            "detect_ms_p50": round(float(np.percentile(times, 50)), 4),
        }


def _period(tick_hz: float, rate_hz: float) -> int:
    """Ticks between steps at ``rate_hz``, as the runtime's SimClock counts them."""
    return max(1, round(tick_hz / rate_hz))
