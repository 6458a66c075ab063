"""Foxglove channels for a run: an MCAP file (``--record``) and/or a live WebSocket server.

Why shaped so: the Foxglove SDK binds channels to sinks through a *context*; one context per
run carries the same channels to every sink (the MCAP writer, the WebSocket server), so the
live view and the file can never disagree, and two runs in one process (tests) never mix.
This module only turns values into Foxglove messages; it knows nothing of the blackboard.
The actor that reads the blackboard and calls it is ``actors/recorder.py``.

Conventions (REP 103/105): metres, radians, x forward, y left, z up. The fixed frame is
``map`` (the InnerModel's ``world``), ``map -> odom`` is the localizer's correction,
``odom -> base_link`` the odometry, and every URDF frame hangs below ``base_link``. The
truth is a frame tree of its own under ``truth/`` (``map -> truth/base_link``,
``map -> truth/hand``). Every message and its log time are stamped with *sim time*
(nanoseconds from the start of the run), so a recording replays on the simulation's clock.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import foxglove
from foxglove import channels as ch
from foxglove import messages as fm

MAP_FRAME = "map"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
TRUTH_PREFIX = "truth/"

TOPICS = (
    "/tf", "/scan", "/map", "/roadmap", "/arm_grid", "/path", "/band", "/goal", "/belief",
    "/particles", "/people", "/objects", "/camera/image", "/camera/calibration", "/events",
    "/report",
)

_WARNING_EVENTS = frozenset({
    "collision", "actor_failed", "goal_refused", "goal_unreachable", "goal_aborted",
    "localization_lost", "path_blocked",
})


def ns(t: float) -> int:
    """Sim seconds -> integer nanoseconds (the MCAP log time)."""
    return int(round(t * 1e9))


def stamp(t: float) -> fm.Timestamp:
    total = ns(t)
    return fm.Timestamp(sec=total // 1_000_000_000, nsec=total % 1_000_000_000)


def quaternion(rotation: NDArray[np.float64]) -> fm.Quaternion:
    """A 3x3 rotation matrix as a unit quaternion (Shepperd's method)."""
    r = rotation
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        w, x, y, z = 0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        w, x, y, z = (r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        w, x, y, z = (r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        w, x, y, z = (r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s
    return fm.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def yaw_quaternion(yaw: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def pose2(x: float, y: float, yaw: float, z: float = 0.0) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=z), orientation=yaw_quaternion(float(yaw)))


def transform(t: float, parent: str, child: str, parent_T_child: NDArray[np.float64]) -> fm.FrameTransform:
    """A 4x4 ``parent_T_child`` as a FrameTransform."""
    m = parent_T_child
    return fm.FrameTransform(
        timestamp=stamp(t), parent_frame_id=parent, child_frame_id=child,
        translation=fm.Vector3(x=float(m[0, 3]), y=float(m[1, 3]), z=float(m[2, 3])),
        rotation=quaternion(m[:3, :3]),
    )


def transform2(t: float, parent: str, child: str, pose: Sequence[float]) -> fm.FrameTransform:
    """A planar ``(x, y, yaw)`` as a FrameTransform."""
    return fm.FrameTransform(
        timestamp=stamp(t), parent_frame_id=parent, child_frame_id=child,
        translation=fm.Vector3(x=float(pose[0]), y=float(pose[1]), z=0.0),
        rotation=yaw_quaternion(float(pose[2])),
    )


def _color(r: float, g: float, b: float, a: float = 1.0) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


def _points(xy: NDArray[np.float64], z: float = 0.02) -> list[fm.Point3]:
    return [fm.Point3(x=float(p[0]), y=float(p[1]), z=z) for p in np.asarray(xy, dtype=float)]


def _line(kind: fm.LinePrimitiveLineType, xy: Any, color: fm.Color, thickness: float,
          indices: Sequence[int] | None = None, z: float = 0.02) -> fm.LinePrimitive:
    return fm.LinePrimitive(
        type=kind, pose=pose2(0.0, 0.0, 0.0), thickness=thickness, scale_invariant=False,
        points=_points(xy, z), color=color, indices=list(indices or []),
    )


class RecordingError(ValueError):
    """A --record file that cannot be written, or a --foxglove address that cannot be served."""


class Recorder:
    """The run's Foxglove context, its channels, and its sinks (file and/or live server).

    ``record``: the MCAP file to write (written to ``FILE.part`` and renamed on close, so a
    reader never sees half a file under the final name). ``serve``: ``(host, port)`` for the
    SDK's WebSocket server.
    """

    def __init__(self, *, record: Path | None = None, serve: tuple[str, int] | None = None,
                 public: bool = False):
        if serve is not None and not public:
            from web.server import is_loopback_host

            if not is_loopback_host(serve[0]):
                raise RecordingError(
                    f"refusing to serve Foxglove on {serve[0]}:{serve[1]}: the Foxglove "
                    "protocol has no authentication, so anyone on the network could watch; "
                    "pass --foxglove-public to mean it (or bind 127.0.0.1)"
                )
        if record is not None and not record.parent.is_dir():
            raise RecordingError(f"{record}: cannot record there: no folder {record.parent}")
        self.context = foxglove.Context()
        self.file = record
        self._part = None if record is None else record.with_name(record.name + ".part")
        self._writer: Any = None
        self._server: Any = None
        if self._part is not None:
            self._part.unlink(missing_ok=True)
            self._writer = foxglove.open_mcap(self._part, allow_overwrite=True, context=self.context)
        if serve is not None:
            try:
                self._server = foxglove.start_server(
                    name="robocog", host=serve[0], port=serve[1], context=self.context
                )
            except Exception as exc:  # the SDK raises its own error type for a bind failure
                self.close()
                raise RecordingError(f"cannot serve Foxglove on {serve[0]}:{serve[1]}: {exc}") from None
        c = self.context
        self.tf = ch.FrameTransformsChannel("/tf", context=c)
        self.scan = ch.LaserScanChannel("/scan", context=c)
        self.map = ch.SceneUpdateChannel("/map", context=c)
        self.roadmap = ch.SceneUpdateChannel("/roadmap", context=c)
        self.arm_grid = ch.PointCloudChannel("/arm_grid", context=c)
        self.path_ch = ch.SceneUpdateChannel("/path", context=c)
        self.band = ch.SceneUpdateChannel("/band", context=c)
        self.goal = ch.PoseInFrameChannel("/goal", context=c)
        self.belief = ch.OdometryChannel("/belief", context=c)
        self.particles = ch.PosesInFrameChannel("/particles", context=c)
        self.people = ch.SceneUpdateChannel("/people", context=c)
        self.objects = ch.SceneUpdateChannel("/objects", context=c)
        self.image = ch.CompressedImageChannel("/camera/image", context=c)
        self.calibration = ch.CameraCalibrationChannel("/camera/calibration", context=c)
        self.events = ch.LogChannel("/events", context=c)
        self.report_ch = foxglove.Channel(
            "/report", schema={"type": "object", "title": "robocog report"},
            message_encoding="json", context=c,
        )

    @property
    def port(self) -> int | None:
        """The live server's bound port (useful with port 0), None without a server."""
        return None if self._server is None else int(self._server.port)

    # --- messages -------------------------------------------------------------------------

    def frames(self, t: float, transforms: Iterable[fm.FrameTransform]) -> None:
        batch = list(transforms)
        if batch:
            self.tf.log(fm.FrameTransforms(transforms=batch), log_time=ns(t))

    def laser(self, t: float, frame: str, ranges: NDArray[np.float64],
              angles: NDArray[np.float64]) -> None:
        """One scan; a ray without a return keeps its ``inf`` (the viewer draws no point)."""
        # LaserScan assumes equally spaced bearings from start to end; ours are.
        self.scan.log(
            fm.LaserScan(
                timestamp=stamp(t), frame_id=frame, pose=pose2(0.0, 0.0, 0.0),
                start_angle=float(angles[0]), end_angle=float(angles[-1]),
                ranges=np.round(ranges, 4).tolist(), intensities=[],
            ),
            log_time=ns(t),
        )

    def walls(self, t: float, segments: NDArray[np.float64], thickness: float,
              height: float) -> None:
        """The map's walls as cubes in ``map``."""
        cubes = []
        for x1, y1, x2, y2 in np.asarray(segments, dtype=float):
            length = math.hypot(x2 - x1, y2 - y1)
            cubes.append(fm.CubePrimitive(
                pose=pose2((x1 + x2) / 2, (y1 + y2) / 2, math.atan2(y2 - y1, x2 - x1), height / 2),
                size=fm.Vector3(x=length + thickness, y=thickness, z=height),
                color=_color(0.55, 0.6, 0.7, 0.9),
            ))
        self.map.log(fm.SceneUpdate(entities=[fm.SceneEntity(
            timestamp=stamp(t), frame_id=MAP_FRAME, id="walls", cubes=cubes,
        )]), log_time=ns(t))

    def world_objects(self, t: float, boxes: Sequence[Mapping[str, Any]],
                      target: NDArray[np.float64] | None) -> None:
        """The world's boxes (unmodeled obstacles) and the arm target, both truth."""
        cubes = [
            fm.CubePrimitive(
                pose=pose2(b["center"][0], b["center"][1], b["yaw"], b["height"] / 2),
                size=fm.Vector3(x=b["size"][0], y=b["size"][1], z=b["height"]),
                color=_color(0.85, 0.55, 0.2, 0.8),
            )
            for b in boxes
        ]
        entities = [fm.SceneEntity(timestamp=stamp(t), frame_id=MAP_FRAME, id="truth/boxes",
                                   cubes=cubes)]
        if target is not None:
            m = np.asarray(target, dtype=float)
            entities.append(fm.SceneEntity(
                timestamp=stamp(t), frame_id=MAP_FRAME, id="truth/arm_target",
                cubes=[fm.CubePrimitive(
                    pose=fm.Pose(position=fm.Vector3(x=float(m[0, 3]), y=float(m[1, 3]),
                                                     z=float(m[2, 3])),
                                 orientation=quaternion(m[:3, :3])),
                    size=fm.Vector3(x=0.04, y=0.04, z=0.01), color=_color(0.2, 0.8, 0.3),
                )],
            ))
        self.objects.log(fm.SceneUpdate(entities=entities), log_time=ns(t))

    def graph(self, t: float, nodes: NDArray[np.float64], edges: NDArray[np.int_]) -> None:
        """G_B: edges as one line list over the nodes (``map``)."""
        line = _line(fm.LinePrimitiveLineType.LineList, nodes, _color(0.4, 0.4, 0.9, 0.6), 0.01,
                     indices=[int(i) for i in np.asarray(edges, dtype=int).ravel()], z=0.01)
        self.roadmap.log(fm.SceneUpdate(entities=[fm.SceneEntity(
            timestamp=stamp(t), frame_id=MAP_FRAME, id="roadmap", lines=[line],
        )]), log_time=ns(t))

    def grid(self, t: float, nodes: NDArray[np.float64]) -> None:
        """G_A's node centres as a point cloud in ``base_link`` (float32 x, y, z)."""
        data = np.ascontiguousarray(np.asarray(nodes, dtype=np.float32).reshape(-1, 3)).tobytes()
        f32 = fm.PackedElementFieldNumericType.Float32
        self.arm_grid.log(fm.PointCloud(
            timestamp=stamp(t), frame_id=BASE_FRAME, pose=pose2(0.0, 0.0, 0.0), point_stride=12,
            fields=[fm.PackedElementField(name=n, offset=4 * i, type=f32)
                    for i, n in enumerate("xyz")],
            data=data,
        ), log_time=ns(t))

    def polyline(self, channel: Any, t: float, entity: str, xy: NDArray[np.float64],
                 color: fm.Color) -> None:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if len(xy) < 2:
            update = fm.SceneUpdate(deletions=[fm.SceneEntityDeletion(
                timestamp=stamp(t), type=fm.SceneEntityDeletionType.MatchingId, id=entity)])
        else:
            update = fm.SceneUpdate(entities=[fm.SceneEntity(
                timestamp=stamp(t), frame_id=MAP_FRAME, id=entity,
                lines=[_line(fm.LinePrimitiveLineType.LineStrip, np.round(xy, 4), color, 0.03)],
            )])
        channel.log(update, log_time=ns(t))

    def path(self, t: float, xy: NDArray[np.float64]) -> None:
        self.polyline(self.path_ch, t, "path", xy, _color(0.1, 0.7, 0.2))

    def band_nodes(self, t: float, xy: NDArray[np.float64]) -> None:
        self.polyline(self.band, t, "band", xy, _color(0.9, 0.3, 0.8))

    def goal_pose(self, t: float, xy: Sequence[float]) -> None:
        self.goal.log(fm.PoseInFrame(timestamp=stamp(t), frame_id=MAP_FRAME,
                                     pose=pose2(xy[0], xy[1], 0.0)), log_time=ns(t))

    def belief_pose(self, t: float, pose: Sequence[float], cov: NDArray[np.float64]) -> None:
        """The belief in ``map`` with its covariance (x, y, yaw -> the 6x6 x y z r p y layout)."""
        cov = np.asarray(cov, dtype=float)
        full = np.zeros((6, 6))
        index = (0, 1, 5)
        for i, a in enumerate(index):
            for j, b in enumerate(index):
                full[a, b] = cov[i, j]
        self.belief.log(fm.Odometry(
            timestamp=stamp(t), frame_id=MAP_FRAME, body_frame_id=BASE_FRAME,
            pose=pose2(*pose), pose_covariance=[float(v) for v in full.ravel()],
        ), log_time=ns(t))

    def particle_poses(self, t: float, particles: NDArray[np.float64]) -> None:
        rows = np.round(np.asarray(particles, dtype=float).reshape(-1, 3), 4)
        self.particles.log(fm.PosesInFrame(
            timestamp=stamp(t), frame_id=MAP_FRAME, poses=[pose2(*row) for row in rows],
        ), log_time=ns(t))

    def persons(self, t: float, truth: NDArray[np.float64] | None, radius: Sequence[float],
                tracked: NDArray[np.float64] | None) -> None:
        """People as cylinders in ``map``: the truth (grey) and, if any, the tracked (orange)."""
        entities = []
        for prefix, rows, color in (("truth/person", truth, _color(0.6, 0.6, 0.6, 0.6)),
                                    ("tracked/person", tracked, _color(1.0, 0.5, 0.0, 0.8))):
            if rows is None:
                continue
            sizes = radius if prefix.startswith("truth") else ()  # tracks: a nominal 0.25 m
            for i, row in enumerate(np.asarray(rows, dtype=float).reshape(-1, 2)):
                r = sizes[i] if i < len(sizes) else 0.25
                entities.append(fm.SceneEntity(
                    timestamp=stamp(t), frame_id=MAP_FRAME, id=f"{prefix}/{i}",
                    cylinders=[fm.CylinderPrimitive(
                        pose=pose2(row[0], row[1], 0.0, 0.85),
                        size=fm.Vector3(x=2 * r, y=2 * r, z=1.7),
                        bottom_scale=1.0, top_scale=1.0, color=color)],
                ))
        self.people.log(fm.SceneUpdate(entities=entities), log_time=ns(t))

    def camera(self, t: float, frame: str, rgb: NDArray[np.uint8], K: NDArray[np.float64],
               quality: int = 80) -> None:
        import cv2

        height, width = rgb.shape[:2]
        ok, jpeg = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]),
                                [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            return
        self.image.log(fm.CompressedImage(timestamp=stamp(t), frame_id=frame,
                                          data=jpeg.tobytes(), format="jpeg"), log_time=ns(t))
        k = np.asarray(K, dtype=float)
        projection = np.zeros((3, 4))
        projection[:, :3] = k
        self.calibration.log(fm.CameraCalibration(
            timestamp=stamp(t), frame_id=frame, width=width, height=height,
            distortion_model="plumb_bob", D=[0.0] * 5, K=[float(v) for v in k.ravel()],
            R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], P=[float(v) for v in projection.ravel()],
        ), log_time=ns(t))

    def event(self, t: float, kind: str, source: str, data: Mapping[str, Any]) -> None:
        level = fm.LogLevel.Warning if kind in _WARNING_EVENTS else fm.LogLevel.Info
        text = kind if not data else f"{kind} {json.dumps(dict(data), default=_jsonable)}"
        self.events.log(fm.Log(timestamp=stamp(t), level=level, message=text, name=source),
                        log_time=ns(t))

    def report(self, t: float, report: Mapping[str, Any]) -> None:
        self.report_ch.log(json.dumps(report, default=_jsonable).encode(), log_time=ns(t))

    # --- lifetime -------------------------------------------------------------------------

    def close(self) -> None:
        """Finish the file (rename ``.part`` to its name) and stop the server; idempotent."""
        if self._server is not None:
            self._server.stop()
            self._server = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            assert self._part is not None and self.file is not None
            os.replace(self._part, self.file)


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)
