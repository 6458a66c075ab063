"""The `tracker` actor: people (and other unmapped things) as tracks on the blackboard.

Thin: once per new ``laser/scan`` it takes the returns into the world through the InnerModel
(the belief's ``tf/base_link``; never the truth), keeps those the map does not explain
(farther than ``UNMODELED_M`` from every wall face, found through a :class:`SegmentGrid`
of the faces: the full points x faces block cost 1.5 ms a scan in the smoke flat and 14 ms
in the apartment) and feeds them to
:class:`robocog.navigation.tracking.PeopleTracker`.

Keys written: ``people/tracks`` (list of dicts: ``id``, ``x``, ``y`` metres world, ``vx``,
``vy`` m/s, ``speed``, ``moving``, ``moved`` (was ever seen walking: a person, not a box),
``static_s`` (standing still this long), ``walk_vx``, ``walk_vy`` (the velocity it last
walked with, m/s), ``width`` metres, ``age_s``; confirmed tracks only),
``people/stats`` (counters). Keys read: ``laser/scan``, ``belief/pose`` and the InnerModel's
transforms. Built from the scenario's knowledge (the map), never from its world.
The band (obstacles and what counts as blocked), the controller (crossing policy) and the
web page read the tracks.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from robocog.keys import PLANNING
from actors.runtime import Actor, ActorContext
from robocog.mapping.segment_grid import SegmentGrid
from robocog.navigation.tracking import PeopleTracker, TrackerConfig, unexplained
from robocog.scenario import Knowledge

UNMODELED_M = 0.12  # the same test as the band's and the controller's
SCAN_MAX_AGE_S = 0.5
FACE_CELL_M = 0.5  # cells of the wall-face index the unexplained-returns test uses


class TrackerActor(Actor):
    name = "tracker"
    stage = PLANNING  # after the localizer (the belief places the scan), before the band
    rate_hz = 20.0
    writes = ("people/*",)
    reads = ("laser/scan", "belief/pose", "node/*", "tf/*")

    def __init__(self, knowledge: Knowledge, config: TrackerConfig | None = None) -> None:
        self.faces = knowledge.map.faces()
        self._face_index = SegmentGrid(self.faces, cell_m=FACE_CELL_M)
        self.tracker = PeopleTracker(config)
        self._scan_stamp: float | None = None
        self.scans = 0

    def setup(self, ctx: ActorContext) -> None:
        self._scan_stamp = None

    def step(self, ctx: ActorContext) -> None:
        scan = ctx.bb.get("laser/scan", None)
        if scan is None or scan.stamp == self._scan_stamp or ctx.now - scan.stamp > SCAN_MAX_AGE_S:
            return
        if ctx.bb.get("belief/pose", None) is None:
            return
        self._scan_stamp = scan.stamp
        points = scan.points()
        world = ctx.bb.transform("world", "laser_link", points)[:, :2] if len(points) else (
            np.empty((0, 2))
        )
        sensor = np.asarray(ctx.bb.transform("world", "laser_link"))[:2, 3]
        free = unexplained(world, self.faces, UNMODELED_M, self._face_index)
        tracks = self.tracker.update(free, sensor, scan.stamp)
        self.scans += 1
        ctx.bb.update(
            {
                "people/tracks": [track.as_dict(scan.stamp) for track in tracks],
                "people/stats": self.stats(),
            }
        )

    def stats(self) -> dict[str, Any]:
        return {
            "scans": self.scans,
            "tracks_started": self.tracker.started,
            "tracks": len(self.tracker.confirmed()),
        }
