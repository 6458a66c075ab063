"""ROS map_server maps: the thresholds and modes as map_server applies them, the pixel to world
placement, the line extraction's accuracy, and the refusals a user would see."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from robocog.geometry import point_segment_distance
from robocog.mapping.ros_map import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    RosMapError,
    extract_segments,
    load_ros_map,
    map_server_values,
    rectangles,
)
from robocog.mapping.segment_grid import SegmentGrid

MAPS = Path(__file__).resolve().parent.parent / "scenarios" / "maps"


def write_map(folder: Path, pixels: np.ndarray, **keys: object) -> Path:
    cv2.imwrite(str(folder / "m.pgm"), pixels)
    doc = {"image": "m.pgm", "resolution": 0.1, "origin": "[1.0, -2.0, 0.0]", "negate": 0,
           "occupied_thresh": 0.65, "free_thresh": 0.196}
    doc.update({k: v for k, v in keys.items()})
    text = "".join(f"{k}: {v}\n" for k, v in doc.items() if v is not None)
    path = folder / "m.yaml"
    path.write_text(text)
    return path


SHADES = np.array([[0, 50, 100, 128, 205, 230, 254, 255]], dtype=np.uint8)


def test_trinary_thresholds_are_strict_as_in_map_server() -> None:
    values = map_server_values(SHADES, "trinary", False, 0.65, 0.196)
    # occ = 1 - p/255: 1.0, .80, .61, .50, .196, .098, .004, 0
    assert values.tolist() == [[OCCUPIED, OCCUPIED, UNKNOWN, UNKNOWN, UNKNOWN, FREE, FREE, FREE]]


def test_negate_swaps_black_and_white() -> None:
    values = map_server_values(SHADES, "trinary", True, 0.65, 0.196)
    # occ = p/255: 0, .196 (not below .196), .39, .50, .80, .90, 1, 1
    assert values.tolist() == [[FREE, UNKNOWN, UNKNOWN, UNKNOWN, OCCUPIED, OCCUPIED, OCCUPIED, OCCUPIED]]


def test_scale_mode_interpolates_between_thresholds_and_alpha_is_unknown() -> None:
    values = map_server_values(SHADES, "scale", False, 0.65, 0.196)
    occ = 1.0 - SHADES[0, 2] / 255.0
    assert values[0, 2] == round((occ - 0.196) / (0.65 - 0.196) * 100)
    assert values[0, 0] == OCCUPIED and values[0, 7] == FREE
    rgba = np.zeros((1, 2, 4), dtype=np.uint8)
    rgba[..., :3] = 255
    rgba[0, 0, 3], rgba[0, 1, 3] = 255, 100
    assert map_server_values(rgba, "scale", False, 0.65, 0.196).tolist() == [[FREE, UNKNOWN]]


def test_raw_mode_is_the_pixel_value() -> None:
    values = map_server_values(np.array([[0, 42, 100, 101, 255]], dtype=np.uint8), "raw",
                               False, 0.65, 0.196)
    assert values.tolist() == [[0, 42, 100, UNKNOWN, UNKNOWN]]


def test_origin_and_resolution_put_a_pixel_at_its_world_point(tmp_path: Path) -> None:
    pixels = np.full((20, 30), 254, dtype=np.uint8)
    pixels[0, 0] = 0  # top-left pixel: occupied
    loaded = load_ros_map(write_map(tmp_path, pixels))
    # 20 rows of 0.1 m: the top-left cell spans x 1.0..1.1, y -2.0 + 1.9 .. -2.0 + 2.0
    centre = loaded.cell_to_world(np.array([[0.5, 0.5]]))[0]
    assert np.allclose(centre, [1.05, -0.05])
    assert not loaded.is_free(np.array([[1.05, -0.05]]))[0]
    assert loaded.is_free(np.array([[1.15, -0.05], [1.05, -1.95]])).all()
    assert loaded.world_to_cell(np.array([[1.05, -1.95]])).tolist() == [[0, 19]]


def test_known_rectangles_extract_to_segments_within_one_cell() -> None:
    free = np.ones((60, 80), dtype=bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False  # outer wall
    free[10:20, 15:40] = False  # a block
    free[35:50, 50:53] = False  # a thin shelf
    segs, mids = extract_segments(free, tolerance_px=0.6)
    # every true boundary edge midpoint lies on a segment, within a tenth of a cell here
    distance = point_segment_distance(mids, segs).min(axis=1)
    assert distance.max() < 0.1
    # and every segment lies on a true boundary (its midpoint within one cell of an edge)
    seg_mid = 0.5 * (segs[:, :2] + segs[:, 2:])
    back = np.min(np.linalg.norm(seg_mid[:, None] - mids[None], axis=2), axis=1)
    assert back.max() <= 1.0
    # the block's faces are where they should be: x from 15 to 40, y from 10 to 20 (cells)
    assert np.isclose(segs[:, [0, 2]].min(), 1.0) and np.isclose(segs[:, [0, 2]].max(), 79.0)
    block = segs[(seg_mid[:, 0] > 14) & (seg_mid[:, 0] < 41) & (seg_mid[:, 1] > 9) & (seg_mid[:, 1] < 21)]
    assert len(block) == 4
    assert np.allclose(sorted(set(block[:, [0, 2]].ravel().round(6))), [15.0, 40.0])
    assert np.allclose(sorted(set(block[:, [1, 3]].ravel().round(6))), [10.0, 20.0])


def test_rectangles_cover_the_solid_cells_exactly() -> None:
    rng = np.random.default_rng(3)
    solid = rng.random((40, 50)) < 0.3
    solid[5:30, 10:20] = True
    boxes = rectangles(solid)
    cover = np.zeros(solid.shape, dtype=int)
    for c0, c1, r0, r1 in boxes:
        cover[r0:r1, c0:c1] += 1
    assert np.array_equal(cover, solid.astype(int))  # every solid cell once, nothing else
    assert len(boxes) < solid.sum()


def test_bundled_maps_load_with_fine_lines() -> None:
    loaded = load_ros_map(MAPS / "depot.yaml")
    assert loaded.mode == "trinary"
    assert loaded.size_m == pytest.approx((30.2, 15.35))
    # a SLAM map's one-cell pits and specks are smoothed over, nothing is lost
    assert loaded.fidelity.mean_m < 0.2 * loaded.resolution
    assert loaded.fidelity.max_m < 3.0 * loaded.resolution
    assert 400 < loaded.free_area_m2 < 460


def test_segment_grid_agrees_with_brute_force() -> None:
    from robocog.localization.raycast import raycast_with_index

    segs = load_ros_map(MAPS / "tb3_sandbox.yaml").segments
    grid = SegmentGrid(segs, cell_m=0.7)
    rng = np.random.default_rng(0)
    points = rng.uniform(-3, 3, size=(200, 2))
    exact = point_segment_distance(points, segs).min(axis=1)
    near = grid.distance(points, reach=0.8)
    assert np.allclose(near[exact <= 0.8], exact[exact <= 0.8])
    angles = rng.uniform(-np.pi, np.pi, size=200)
    ranges, index = grid.raycast(points, angles, max_range=10.0)
    brute, brute_index = raycast_with_index(points, angles[:, None], segs, max_range=10.0)
    assert np.allclose(ranges, brute[:, 0], atol=1e-4)
    assert np.array_equal(index[np.isfinite(ranges)], brute_index[np.isfinite(ranges), 0])


def test_corridor_candidates_hold_every_segment_near_a_long_edge_and_not_its_whole_box() -> None:
    from robocog.geometry import segment_segment_distance

    segs = load_ros_map(MAPS / "tb3_sandbox.yaml").segments
    grid = SegmentGrid(segs, cell_m=0.7)
    rng = np.random.default_rng(1)
    a, b = rng.uniform(-3, 3, size=(60, 2)), rng.uniform(-3, 3, size=(60, 2))
    query, seg = grid.corridor_candidates(a, b, reach=0.4)
    near = segment_segment_distance(np.hstack([a, b]), segs) <= 0.4
    found = np.zeros_like(near)
    found[query, seg] = True
    assert not (near & ~found).any()  # nothing within reach is missed
    assert len(set(zip(query.tolist(), seg.tolist()))) == len(query)  # each pair once
    box_query, _ = grid.candidates(np.minimum(a, b) - 0.4, np.maximum(a, b) + 0.4)
    assert len(query) < 0.7 * len(box_query)  # fewer than the edges' bounding boxes hold


def test_corridor_pairs_gather_the_corridor_cells_segments() -> None:
    from robocog.geometry import complex_points

    segs = load_ros_map(MAPS / "tb3_sandbox.yaml").segments
    grid = SegmentGrid(segs, cell_m=0.7)
    rng = np.random.default_rng(2)
    a = rng.uniform(-3, 3, size=(80, 2))
    b = a + rng.normal(0.0, 1.5, size=(80, 2))
    b[:10] = a[:10]  # a motion that does not move
    query, seg = grid.corridor_candidates(a, b, reach=0.4)
    pair_query, pair_seg = grid.corridor_pairs(complex_points(a), complex_points(b), reach=0.4)
    pairs = set(zip(pair_query.tolist(), pair_seg.tolist()))
    assert pairs >= set(zip(query.tolist(), seg.tolist()))
    # the same cells, except that a box off the grid is clamped to its border cells
    top = grid.origin + grid.cell_m * np.array(grid.shape)
    within = np.all((np.minimum(a, b) - 0.4 >= grid.origin) & (np.maximum(a, b) + 0.4 < top), 1)
    assert 20 < within.sum() < len(a)
    assert {p for p in pairs if within[p[0]]} == {
        p for p in zip(query.tolist(), seg.tolist()) if within[p[0]]
    }


@pytest.mark.parametrize(
    ("keys", "image", "expected"),
    [
        ({}, b"not an image", "image: 'm.pgm' is not a readable image"),
        ({"image": "gone.pgm"}, None, "image: file 'gone.pgm' not found"),
        ({"occupied_thresh": 1.5}, None, "occupied_thresh: must be in [0, 1]"),
        ({"free_thresh": 0.9}, None, "free_thresh: must not exceed occupied_thresh"),
        ({"mode": "fancy"}, None, "mode: expected one of trinary, scale, raw"),
        ({"resolution": None}, None, "resolution: required key is missing"),
    ],
)
def test_bad_maps_are_refused_in_one_line(tmp_path: Path, keys: dict, image: bytes | None,
                                          expected: str) -> None:
    path = write_map(tmp_path, np.full((4, 4), 254, dtype=np.uint8), **keys)
    if image is not None:
        (tmp_path / "m.pgm").write_bytes(image)
    with pytest.raises(RosMapError) as caught:
        load_ros_map(path)
    message = str(caught.value)
    assert "\n" not in message and message.startswith(str(path)) and expected in message


def test_the_simulated_walls_close_a_free_region_at_the_images_edge(tmp_path: Path) -> None:
    # The line map ends a free region at the image's edge with a wall line; the simulated
    # world must have a wall there too, or the laser sees past it (a warehouse lost itself).
    pixels = np.full((10, 20), 254, dtype=np.uint8)  # all free, 5 cm cells: 1.0 x 0.5 m
    occupancy = load_ros_map(write_map(tmp_path, pixels, resolution=0.05, origin=[0.0, 0.0, 0.0]))
    boxes = occupancy.wall_boxes()

    def covered(point: tuple[float, float]) -> bool:
        x, y = point
        near_x = np.abs(x - boxes[:, 0]) <= boxes[:, 2] / 2
        near_y = np.abs(y - boxes[:, 1]) <= boxes[:, 3] / 2
        return bool((near_x & near_y).any())

    for outside in ((-0.02, 0.25), (1.02, 0.25), (0.5, -0.02), (0.5, 0.52)):
        assert covered(outside), outside
    assert not covered((0.5, 0.25)) and not covered((0.03, 0.03))
