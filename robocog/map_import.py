"""``python -m robocog map import FILE.yaml [--out FILE.toml]``: a ROS map, summarised and
turned into a scenario skeleton to edit.

What a user needs before driving on a map they already have: does it load, how big is it,
how much of it is free, how many lines does it become and how faithful are they, how long
does it take. Then a scenario that runs as written -- the robot in the middle of the largest
free region (the free cell farthest from anything), a tour task -- for them to add people,
boxes and expectations to. An existing file is never overwritten.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TextIO

import cv2
import numpy as np

from robocog.mapping.ros_map import DEFAULT_LINE_TOLERANCE_M, OccupancyMap, load_ros_map

SKELETON = """\
# Scenario skeleton written by `python -m robocog map import {source}`.
# Edit the start, add [[world.people]] and [[world.boxes]], set [expect], then
#   python -m robocog run {name}.toml
name = "{name}"
seed = 0
duration_s = {duration:g}

[map]
ros_map = "{ros_map}"  # relative to this file
line_tolerance_m = {tolerance:g}

[robot]
start = [{x:.3f}, {y:.3f}, 0.0]  # the free cell farthest from any wall

[planner]
prm_density = 1.5  # roadmap nodes per square metre of free space ...
prm_nodes = 20000  # ... at most this many

[[tasks]]
kind = "tour"
distance_m = {distance:g}

[expect]
max_collisions = 0
"""


def summary(occupancy: OccupancyMap) -> list[str]:
    """Lines describing a loaded map: size, free area, segments, fidelity, load time."""
    width, height = occupancy.size_m
    rows, cols = occupancy.free.shape
    fidelity = occupancy.fidelity
    return [
        (
            f"map {occupancy.path}: {cols} x {rows} cells at {occupancy.resolution:g} m "
            f"({width:.1f} x {height:.1f} m), mode {occupancy.mode}"
        ),
        (
            f"  free area {occupancy.free_area_m2:.1f} m^2 "
            f"({100 * occupancy.free.mean():.0f} % of the image)"
        ),
        (
            f"  {occupancy.segments.shape[0]} segments at line tolerance "
            f"{occupancy.line_tolerance_m:g} m; fidelity over {fidelity.edges} boundary cell "
            f"edges: mean {fidelity.mean_m * 1000:.1f} mm, max {fidelity.max_m * 1000:.1f} mm"
        ),
        (
            f"  {occupancy.wall_boxes().shape[0]} wall boxes in the simulator; "
            f"loaded in {occupancy.load_time_s:.2f} s"
        ),
    ]


def start_pose(occupancy: OccupancyMap) -> tuple[float, float]:
    """World x, y of the largest free region's cell farthest from its border."""
    region = np.pad(occupancy.largest_free_region().astype(np.uint8), 1)
    distance = cv2.distanceTransform(region, cv2.DIST_L2, 5)[1:-1, 1:-1]
    row, col = np.unravel_index(int(np.argmax(distance)), distance.shape)
    x, y = occupancy.cell_to_world(np.array([[col + 0.5, row + 0.5]]))[0]
    return float(x), float(y)


def import_map(
    source: Path, out: Path | None, tolerance: float | None, stream: TextIO
) -> Path | None:
    """Load ``source``, print its summary to ``stream`` and write the skeleton to ``out``.

    Raises RosMapError for an unusable map, FileExistsError when ``out`` exists.
    """
    if out is not None and out.exists():
        raise FileExistsError(f"{out}: already exists; not overwritten (choose another --out)")
    occupancy = load_ros_map(source, tolerance or DEFAULT_LINE_TOLERANCE_M)
    for line in summary(occupancy):
        print(line, file=stream)
    if out is None:
        return None
    x, y = start_pose(occupancy)
    ros_map = Path(os.path.relpath(source.resolve(), out.resolve().parent)).as_posix()
    area = occupancy.free_area_m2
    distance = max(20.0, round(min(300.0, 0.1 * area), -1))
    text = SKELETON.format(
        source=source.as_posix(),
        name=out.stem,
        duration=max(300.0, 4.0 * distance),
        ros_map=ros_map,
        tolerance=occupancy.line_tolerance_m,
        x=x,
        y=y,
        distance=distance,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "x", encoding="utf-8") as handle:
        handle.write(text)
    print(f"wrote {out}: start ({x:.2f}, {y:.2f}), a {distance:g} m tour", file=stream)
    return out
