"""AprilTags (tag36h11): images to texture the simulator with, and detection with pose.

One module serves both sides of the camera, so the drawn tag and the detected tag agree on
what "the tag" is:

* :func:`tag_image` draws the square a plate shows: the tag's black-bordered code
  (8 x 8 cells for 36h11) inside a one-cell white quiet border, 10 x 10 cells in all. The
  black square is therefore ``BLACK_FRACTION = 0.8`` of the plate side: a plate of side
  ``s`` carries a tag of size ``0.8 s`` (the AprilTag "tag size" is the black square's
  outer edge, which is what pose estimation needs).
* :func:`detect_tags` finds tags in an image and solves each one's pose with
  ``SOLVEPNP_IPPE_SQUARE``.

The tag frame follows OpenCV's marker convention: origin at the tag centre, ``x`` to the
right and ``y`` up as seen by someone facing the tag upright, ``z`` out of the face toward
that viewer. Corner order is top-left, top-right, bottom-right, bottom-left, which in the
tag frame are ``(-h, h), (h, h), (h, -h), (-h, -h)`` with ``h`` half the black side.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from robocog.geometry import Mat4, make_transform

FAMILY = "tag36h11"
CODE_CELLS = 8  # black border + 6 x 6 data cells
PLATE_CELLS = CODE_CELLS + 2  # one white quiet cell each side
BLACK_FRACTION = CODE_CELLS / PLATE_CELLS  # black square side / plate side = 0.8
MAX_TAG_ID = 586
HAND_TAG_ID = 586  # the tag on the back of the robot's hand (last id of the family)


@dataclass(frozen=True)
class Detection:
    """One detected tag.

    ``corners``: (4, 2) pixels, OpenCV convention (x right, y down, integer = pixel centre),
    top-left, top-right, bottom-right, bottom-left of the black square.
    ``camera_T_tag``: 4x4, the tag frame (module docstring) in the optical camera frame
    (z forward, x right, y down), metres.
    ``reprojection_error``: RMS pixels of the chosen pose.
    """

    id: int
    corners: NDArray[np.float64]
    camera_T_tag: Mat4
    reprojection_error: float


def _dictionary() -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)


def tag_image(tag_id: int, pixels: int = 200) -> NDArray[np.uint8]:
    """The plate image of ``tag_id``: (pixels, pixels) uint8 grey, tag upright.

    ``pixels`` must be a multiple of 10 so that every cell has whole pixels; the black
    square spans the central ``BLACK_FRACTION`` of the image.
    """
    if not 0 <= tag_id <= MAX_TAG_ID:
        raise ValueError(f"tag id {tag_id} is outside tag36h11's 0..{MAX_TAG_ID}")
    if pixels <= 0 or pixels % PLATE_CELLS:
        raise ValueError(f"pixels must be a positive multiple of {PLATE_CELLS}, got {pixels}")
    cell = pixels // PLATE_CELLS
    code = cv2.aruco.generateImageMarker(_dictionary(), tag_id, CODE_CELLS * cell, borderBits=1)
    plate = cv2.copyMakeBorder(code, cell, cell, cell, cell, cv2.BORDER_CONSTANT, value=255)
    return np.asarray(plate, dtype=np.uint8)


def write_tag_texture(tag_id: int, directory: str | Path, pixels: int = 200) -> Path:
    """Write the plate image of ``tag_id`` as an RGB PNG in ``directory``; reuse it if present."""
    directory = Path(directory)
    path = directory / f"{FAMILY}_{tag_id:03d}_{pixels}px.png"
    if not path.is_file():
        directory.mkdir(parents=True, exist_ok=True)
        rgb = cv2.cvtColor(tag_image(tag_id, pixels), cv2.COLOR_GRAY2BGR)
        if not cv2.imwrite(str(path), rgb):
            raise OSError(f"could not write tag texture {path}")
    return path


def tag_object_points(tag_size_m: float) -> NDArray[np.float64]:
    """(4, 3) corners of a black square of side ``tag_size_m`` in the tag frame, metres."""
    h = 0.5 * tag_size_m
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@cache
def _detector() -> cv2.aruco.ArucoDetector:
    parameters = cv2.aruco.DetectorParameters()
    # AprilTag's edge-fitting refinement measured best on pybullet's (aliased) renders:
    # mean 5 mm / 2.3 deg at 0.8-1.6 m for a 0.16 m tag, against 7.5 mm for SUBPIX.
    parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
    return cv2.aruco.ArucoDetector(_dictionary(), parameters)


def detect_tags(
    image: NDArray[np.uint8],
    camera_matrix: NDArray[np.float64],
    dist_coeffs: NDArray[np.float64] | None,
    tag_size_m: float | dict[int, float],
) -> list[Detection]:
    """Detect tag36h11 tags in ``image`` and estimate each one's pose in the camera.

    image: (H, W) grey or (H, W, 3) BGR/RGB uint8 (colour order does not matter here).
    camera_matrix: (3, 3) pinhole K, pixels. dist_coeffs: OpenCV distortion or None.
    tag_size_m: black-square side in metres, one for all tags or a dict id -> side
    (tags whose id is missing from the dict are skipped).

    IPPE_SQUARE returns the two poses a planar square allows (the "flip" ambiguity: the
    tag tilted toward or away from the camera by the same angle). The one with the smaller
    reprojection error is kept; a pose whose face points away from the camera is never
    kept. At long range or a head-on view the two are nearly equally good and the tilt
    is uncertain: callers that need the tilt should prefer close, oblique views.

    Measured on SimWorld renders (640 x 480, 60 deg, 0.16 m tag, no anti-aliasing):
    position within 1-5 mm out to 1.5 m and 13-34 mm at 2 m; rotation within 0.04 rad when
    seen 0.4 rad or more off the tag's normal, but up to 0.17 rad nearly head-on at 1.5 m.
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners_list, ids, _ = _detector().detectMarkers(grey)
    if ids is None:
        return []
    distortion = np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, dtype=float)
    detections = []
    for corners, tag_id in zip(corners_list, ids.ravel(), strict=True):
        size = tag_size_m.get(int(tag_id)) if isinstance(tag_size_m, dict) else tag_size_m
        if size is None:
            continue
        pixels = corners.reshape(4, 2).astype(np.float64)
        pose = _solve_square(pixels, size, np.asarray(camera_matrix, float), distortion)
        if pose is not None:
            detections.append(Detection(int(tag_id), pixels, pose[0], pose[1]))
    return detections


def _solve_square(
    pixels: NDArray[np.float64],
    size: float,
    camera_matrix: NDArray[np.float64],
    distortion: NDArray[np.float64],
) -> tuple[Mat4, float] | None:
    """The better of IPPE_SQUARE's two poses as (camera_T_tag, rms pixels), or None."""
    count, rvecs, tvecs, errors = cv2.solvePnPGeneric(
        tag_object_points(size),
        pixels,
        camera_matrix,
        distortion,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    best: tuple[Mat4, float] | None = None
    for index in range(count):
        rotation = np.asarray(cv2.Rodrigues(rvecs[index])[0], dtype=np.float64)
        translation = np.asarray(tvecs[index], dtype=np.float64).ravel()
        faces_camera = float(rotation[:, 2] @ translation) < 0.0
        error = float(np.ravel(errors)[index])
        if faces_camera and translation[2] > 0.0 and (best is None or error < best[1]):
            best = (make_transform(rotation, translation), error)
    return best
