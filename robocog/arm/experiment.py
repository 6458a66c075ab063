"""The arm experiment of the paper (3.2), as plain functions: what is injected, where the
targets are, how a trial is scored, and the per-level statistics and plots of the report.

Shared by three sides that must agree without talking to each other:

- the simulator injects :class:`ArmCalibration` into the simulated arm (never into the model
  the arm plans with) and draws the target's two marker tags at ``target @ target_T_markers``;
- the arm actor recovers the target from the markers it sees (:func:`target_from_markers`);
- the experiment's recorder (evaluator side, the only reader of ground truth) scores each
  trial with :func:`pose_error` and :func:`level_statistics` turns the trials into the
  report's ``arm.levels``.

The calibration error at level L is the paper's: every encoder off by L x 1.5 deg with a
random sign, every joint origin displaced by L x 5 mm in a random direction (see
:mod:`robocog.arm.kinematics`), drawn from a generator seeded by ``(seed, stream, L)``, so a
level's arm is the same in every run and in every process. Backlash is a dead band of
``backlash_rad`` on each arm joint: after a reversal the link lags its motor by half of it.

Frames: poses are 4x4 ``base_T_<frame>`` in ``base_link`` unless named otherwise; errors are
metres and radians. matplotlib is optional: :func:`plot_levels` says so and draws nothing
when it is missing.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
import zlib
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robocog.geometry import Array, Mat4, make_transform, matrix_to_rpy, rot_axis, rpy_to_matrix
from robocog.arm.kinematics import ARM_JOINTS, encoder_offsets, origin_displacements, pose_error
from robocog.urdf import parse_urdf

CALIBRATION_STREAM = zlib.crc32(b"arm_calibration")
TARGET_STREAM = zlib.crc32(b"arm_experiment_targets")

GRASP_FRAME = "grasp_frame"
HAND_TAG_LINK = "hand_tag_link"

TARGET_TAG_IDS = (584, 585)
"""The target's two marker tags (tag36h11); the hand carries 586 (``robocog.perception.tags.HAND_TAG_ID``)."""

TARGET_PLATE_M = 0.10
"""Side of a target marker's plate, metres (its black square is 0.8 of it)."""

MARKER_OFFSETS_M = {
    584: (0.041, 0.213, -0.157),
    585: (0.261, -0.031, -0.069),
}
"""Where each marker's tag frame sits relative to the hand tag's frame with the hand on the
target (metres, in that frame; the markers face the way the hand tag does). Chosen for how
the head sees a target at the middle of the experiment's box: 0.17 m to either side across
the image (a 0.34 m baseline, which pins the target's rotation about the view axis, and
clear of the hand), 0.2 m beyond the hand tag along the line of sight (the hand may hide a
marker, a marker never hides the hand) and 5 cm up the image (away from the forearm, which
comes up from the bottom of the image)."""


# --- what is injected into the simulated arm ------------------------------------------------


@dataclass(frozen=True)
class ArmCalibration:
    """The calibration errors of the simulated arm at one level.

    offsets: (7,) rad, true angle minus encoder reading, per joint of ``joints``.
    displacements: (7, 3) m, added to each joint's URDF origin (parent link frame).
    backlash_rad: width of the dead band on direction reversal, every arm joint.
    """

    level: int
    offsets: Array
    displacements: Array
    backlash_rad: float = 0.0
    seed: int = 0
    joints: tuple[str, ...] = ARM_JOINTS

    @classmethod
    def draw(cls, level: int, seed: int, backlash_rad: float = 0.0) -> ArmCalibration:
        """The errors of ``level``, from the generator seeded by ``(seed, stream, level)``."""
        rng = np.random.default_rng([seed, CALIBRATION_STREAM, int(level)])
        offsets = encoder_offsets(level, rng, len(ARM_JOINTS))
        displacements = origin_displacements(level, rng, len(ARM_JOINTS))
        return cls(int(level), offsets, displacements, float(backlash_rad), int(seed))

    @property
    def nominal(self) -> bool:
        """No error at all: the simulated arm is the model."""
        return not (np.any(self.offsets) or np.any(self.displacements) or self.backlash_rad)

    def offset_of(self, joint: str) -> float:
        return float(self.offsets[self.joints.index(joint)]) if joint in self.joints else 0.0

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON types, for ``truth/arm_calibration`` and the report."""
        return {
            "level": self.level,
            "seed": self.seed,
            "backlash_rad": self.backlash_rad,
            "offsets_rad": dict(zip(self.joints, np.round(self.offsets, 9).tolist(), strict=True)),
            "displacements_m": dict(
                zip(self.joints, np.round(self.displacements, 9).tolist(), strict=True)
            ),
        }


def perturbed_urdf_text(urdf_path: str | Path, calibration: ArmCalibration) -> str:
    """The URDF of ``urdf_path`` with each arm joint's ``<origin xyz>`` displaced.

    Mesh file names are made absolute (relative to the original file's folder), so the text
    may be written anywhere. Everything else is left as it was.
    """
    source = Path(urdf_path).resolve()
    root = ET.fromstring(source.read_text(encoding="utf-8"))
    shifts = dict(zip(calibration.joints, calibration.displacements, strict=True))
    for joint in root.iter("joint"):
        shift = shifts.get(joint.get("name", ""))
        if shift is None:
            continue
        origin = joint.find("origin")
        if origin is None:
            origin = ET.SubElement(joint, "origin")
        xyz = np.array([float(v) for v in (origin.get("xyz") or "0 0 0").split()])
        origin.set("xyz", " ".join(repr(float(v)) for v in xyz + shift))
    for mesh in root.iter("mesh"):
        name = mesh.get("filename", "")
        if name and not name.startswith(("/", "package://", "file://")):
            mesh.set("filename", str(source.parent / name))
    return ET.tostring(root, encoding="unicode")


# --- the target and its marker --------------------------------------------------------------


def grasp_T_hand_tag(urdf_path: str | Path) -> Mat4:
    """The hand tag's frame in the grasp frame (fixed joints after the wrist), from the URDF."""
    model = parse_urdf(urdf_path)
    base_T_grasp = model.link_pose(GRASP_FRAME)
    base_T_tag = model.link_pose(HAND_TAG_LINK)
    return np.asarray(np.linalg.solve(base_T_grasp, base_T_tag), dtype=np.float64)


def target_T_markers(urdf_path: str | Path) -> dict[int, Mat4]:
    """Each marker's tag frame in the target's frame (see :data:`MARKER_OFFSETS_M`)."""
    grasp_T_tag = grasp_T_hand_tag(urdf_path)
    return {
        tag_id: grasp_T_tag @ make_transform(translation=np.asarray(offset, dtype=float))
        for tag_id, offset in MARKER_OFFSETS_M.items()
    }


def _frame(first: Array, second: Array) -> Array:
    """Orthonormal 3x3 with x along ``first`` and y along ``second``'s part orthogonal to it."""
    x_axis = first / np.linalg.norm(first)
    y_axis = second - (second @ x_axis) * x_axis
    y_axis /= np.linalg.norm(y_axis)
    return np.column_stack([x_axis, y_axis, np.cross(x_axis, y_axis)])


def target_from_markers(
    seen: Mapping[int, Mat4], target_T_marker: Mapping[int, Mat4]
) -> Mat4 | None:
    """The target pose from the markers seen (``frame_T_marker`` by id, any one frame).

    Both: the rotation that maps the layout's baseline (marker to marker) and the markers'
    normal onto the seen ones, the position that puts the layout's midpoint on the seen
    midpoint; neither relies on a single small tag's in-plane rotation, a long lever from a
    marker to the target. One: that marker's pose alone. None: neither.
    """
    ids = [tag for tag in target_T_marker if tag in seen]
    if len(ids) >= 2:
        a, b = (np.asarray(seen[tag]) for tag in ids[:2])
        layout_a, layout_b = (np.asarray(target_T_marker[tag]) for tag in ids[:2])
        seen_frame = _frame(b[:3, 3] - a[:3, 3], a[:3, 2] + b[:3, 2])
        layout_frame = _frame(layout_b[:3, 3] - layout_a[:3, 3], layout_a[:3, 2] + layout_b[:3, 2])
        rotation = seen_frame @ layout_frame.T
        position = 0.5 * (a[:3, 3] + b[:3, 3]) - rotation @ (
            0.5 * (layout_a[:3, 3] + layout_b[:3, 3])
        )
        return make_transform(rotation, position)
    if ids:
        return np.asarray(seen[ids[0]]) @ np.linalg.inv(target_T_marker[ids[0]])
    return None


def pose_to_event(pose: Mat4, frame: str = "base_link") -> dict[str, Any]:
    """``{x, y, z, roll, pitch, yaw, frame}`` of a 4x4 pose (metres, rad, URDF fixed axes)."""
    roll, pitch, yaw = matrix_to_rpy(np.asarray(pose)[:3, :3])
    x, y, z = (float(v) for v in np.asarray(pose)[:3, 3])
    return {"x": x, "y": y, "z": z, "roll": roll, "pitch": pitch, "yaw": yaw, "frame": frame}


def event_to_pose(data: Mapping[str, Any]) -> Mat4:
    """The 4x4 pose of an ``arm_target``-shaped mapping; raises ValueError when malformed."""
    try:
        position = np.array([float(data["x"]), float(data["y"]), float(data["z"])])
        angles = [float(data.get(key, 0.0)) for key in ("roll", "pitch", "yaw")]
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"a pose needs numbers x, y, z (and roll, pitch, yaw): {error}") from None
    if not np.all(np.isfinite([*position, *angles])):
        raise ValueError("a pose must be finite")
    return make_transform(rpy_to_matrix(*angles), position)


def sample_targets(
    count: int,
    box_lower: Sequence[float],
    box_upper: Sequence[float],
    orientation_rpy: Sequence[float],
    tilt_rad: float,
    seed: int,
) -> list[Mat4]:
    """``count`` target poses: positions uniform in the box, the orientation tilted about a
    uniformly random axis (hand frame) by an angle uniform in [0, tilt_rad]. Seeded."""
    rng = np.random.default_rng([seed, TARGET_STREAM])
    nominal = rpy_to_matrix(*orientation_rpy)
    targets = []
    for _ in range(count):
        position = rng.uniform(box_lower, box_upper)
        axis = rng.normal(size=3)
        tilt = rot_axis(axis / np.linalg.norm(axis), rng.uniform(0.0, tilt_rad))
        targets.append(make_transform(nominal @ tilt, position))
    return targets


# --- trials and their statistics ------------------------------------------------------------


@dataclass
class TrialRecord:
    """One reach of the experiment. Errors: metres and radians, hand against target.

    true_*: ground truth at the end of the reach; seen_*: as the camera measured it then;
    open_*: the first measurement of the reach, the arm having moved on joint feedback only
    (the open-loop baseline); iterations: camera measurements the servo used.
    """

    phase: str  # "main", "learn_first", "learn_second"
    level: int
    trial: int
    reach_id: str
    servo_success: bool = False
    reason: str = ""
    iterations: int = 0
    time_s: float = 0.0
    seen_m: float | None = None
    seen_rad: float | None = None
    true_m: float | None = None
    true_rad: float | None = None
    open_true_m: float | None = None
    open_true_rad: float | None = None
    open_seen_m: float | None = None
    open_seen_rad: float | None = None
    target_markers: int = 0  # markers the target was seen with (0: the target as given)
    measurements: list[dict[str, float]] = field(default_factory=list)

    def success(self, tol_m: float, tol_rad: float) -> bool:
        """Judged on the truth: within ``tol_m`` and ``tol_rad`` at the end of the reach."""
        return (
            self.true_m is not None
            and self.true_rad is not None
            and self.true_m < tol_m
            and self.true_rad < tol_rad
        )

    def as_dict(self) -> dict[str, Any]:
        row = asdict(self)
        row.pop("measurements")
        return {k: round(v, 7) if isinstance(v, float) else v for k, v in row.items()}


def true_error(truth_hand: Mat4, truth_target: Mat4) -> tuple[float, float]:
    """(m, rad) between the true hand and the true target (both world frame)."""
    return pose_error(np.asarray(truth_hand), np.asarray(truth_target))


def _describe(values: Iterable[float | None]) -> dict[str, float | None]:
    array = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if array.size == 0:
        return {"mean": None, "std": None, "median": None, "p95": None, "max": None}
    return {
        "mean": round(float(array.mean()), 7),
        "std": round(float(array.std()), 7),
        "median": round(float(np.median(array)), 7),
        "p95": round(float(np.percentile(array, 95)), 7),
        "max": round(float(array.max()), 7),
    }


def level_statistics(
    records: Sequence[TrialRecord], level: int, tol_m: float, tol_rad: float
) -> dict[str, Any]:
    """The report's entry for one level, from its main trials."""
    rows = [r for r in records if r.phase == "main" and r.level == level]
    successes = sum(r.success(tol_m, tol_rad) for r in rows)
    iterations = np.array([r.iterations for r in rows], dtype=float)
    failures = Counter(r.reason or "servo gave up" for r in rows if not r.success(tol_m, tol_rad))
    return {
        "level": level,
        "trials": len(rows),
        "successes": int(successes),
        "success_rate": round(successes / len(rows), 4) if rows else None,
        "servo_successes": int(sum(r.servo_success for r in rows)),
        "true_translation_m": _describe(r.true_m for r in rows),
        "true_rotation_rad": _describe(r.true_rad for r in rows),
        "seen_translation_m": _describe(r.seen_m for r in rows),
        "seen_rotation_rad": _describe(r.seen_rad for r in rows),
        "iterations": {
            "mean": round(float(iterations.mean()), 4) if rows else None,
            "median": float(np.median(iterations)) if rows else None,
            "max": int(iterations.max()) if rows else None,
        },
        "time_s": _describe(r.time_s for r in rows),
        "open_loop": {
            "true_translation_m": _describe(r.open_true_m for r in rows),
            "true_rotation_rad": _describe(r.open_true_rad for r in rows),
            "seen_translation_m": _describe(r.open_seen_m for r in rows),
            "seen_rotation_rad": _describe(r.open_seen_rad for r in rows),
        },
        "target_seen_with_both_markers": int(sum(r.target_markers == 2 for r in rows)),
        "failures": dict(sorted(failures.items())),
    }


def learning_statistics(records: Sequence[TrialRecord]) -> dict[str, Any] | None:
    """First and second pass of the learning phase: iterations, and their ratio."""
    first = [r for r in records if r.phase == "learn_first"]
    second = [r for r in records if r.phase == "learn_second"]
    if not first:
        return None
    total_first = sum(r.iterations for r in first)
    total_second = sum(r.iterations for r in second)
    return {
        "level": first[0].level,
        "targets": len(first),
        "first_pass_iterations": {
            "total": total_first,
            "mean": round(total_first / len(first), 4),
            "median": float(np.median([r.iterations for r in first])),
        },
        "second_pass_iterations": {
            "total": total_second,
            "mean": round(total_second / len(second), 4) if second else None,
            "median": float(np.median([r.iterations for r in second])) if second else None,
        },
        "ratio": round(total_second / total_first, 4) if second and total_first else None,
        "second_pass_successes_seen": int(sum(r.servo_success for r in second)),
    }


def experiment_checks(
    levels: Sequence[dict[str, Any]],
    learning: dict[str, Any] | None,
    min_success_rates: Sequence[float | None],
    max_median_iterations: float | None,
    max_learning_ratio: float | None,
) -> list[dict[str, Any]]:
    """The experiment's bounds, each ``{name, value, min|max, ok}`` as the report's checks."""
    checks: list[dict[str, Any]] = []
    for entry, minimum in zip(levels, min_success_rates, strict=True):
        level = entry["level"]
        if minimum is not None:
            value = entry["success_rate"]
            checks.append(
                {
                    "name": f"arm.level_{level}.success_rate",
                    "value": value,
                    "min": minimum,
                    "ok": value is not None and value >= minimum,
                }
            )
        if max_median_iterations is not None:
            value = entry["iterations"]["median"]
            checks.append(
                {
                    "name": f"arm.level_{level}.median_iterations",
                    "value": value,
                    "max": max_median_iterations,
                    "ok": value is not None and value <= max_median_iterations,
                }
            )
    if max_learning_ratio is not None:
        value = None if learning is None else learning["ratio"]
        checks.append(
            {
                "name": "arm.learning.ratio",
                "value": value,
                "max": max_learning_ratio,
                "ok": value is not None and value <= max_learning_ratio,
            }
        )
    return checks


def plot_levels(
    records: Sequence[TrialRecord],
    levels: Sequence[int],
    path_for: Any,
    tol_m: float,
    tol_rad: float,
) -> tuple[list[Path], str | None]:
    """One PNG per level like the paper's Fig. 7 (b, c); ``path_for(level)`` names the file.

    Top: translation error per trial (mm), bottom: rotation error (rad); closed loop true and
    seen on the left axis, the open-loop baseline on the right axis, the standard deviations
    in the legend. Returns (files written, None) or ([], why nothing was drawn).
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return [], "matplotlib is not installed (pip install 'robocog[plot]'): no arm plots"
    written: list[Path] = []
    for level in levels:
        rows = [r for r in records if r.phase == "main" and r.level == level]
        if not rows:
            continue
        trials = np.arange(1, len(rows) + 1)
        figure, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        series = [
            ("translation (mm)", 1e3, "true_m", "seen_m", "open_true_m", tol_m),
            ("rotation (rad)", 1.0, "true_rad", "seen_rad", "open_true_rad", tol_rad),
        ]
        for axis, (label, scale, true_key, seen_key, open_key, tol) in zip(axes, series, strict=True):
            true = np.array([_nan(getattr(r, true_key)) for r in rows]) * scale
            seen = np.array([_nan(getattr(r, seen_key)) for r in rows]) * scale
            open_loop = np.array([_nan(getattr(r, open_key)) for r in rows]) * scale
            axis.plot(trials, true, "o-", ms=3, lw=0.8, label=f"closed loop, true (std {np.nanstd(true):.3g})")
            axis.plot(trials, seen, "x", ms=3, label=f"closed loop, seen (std {np.nanstd(seen):.3g})")
            axis.axhline(tol * scale, color="grey", ls="--", lw=0.8, label="success bound")
            axis.set_ylabel(f"error, {label}")
            other = axis.twinx()
            other.plot(trials, open_loop, "s", ms=2, color="tab:red", alpha=0.5,
                       label=f"open loop, true (std {np.nanstd(open_loop):.3g})")
            other.set_ylabel(f"open loop, {label}", color="tab:red")
            lines = axis.get_legend_handles_labels()
            more = other.get_legend_handles_labels()
            axis.legend(lines[0] + more[0], lines[1] + more[1], fontsize=7, loc="upper left")
        axes[1].set_xlabel("trial")
        figure.suptitle(f"arm calibration level {level}: {len(rows)} trials")
        figure.tight_layout()
        path = Path(path_for(level))
        path.parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(path, dpi=100)
        plt.close(figure)
        written.append(path)
    return written, None


def _nan(value: float | None) -> float:
    return float("nan") if value is None else float(value)


def hand_tag_size(urdf_path: str | Path) -> float:
    """Side (m) of the hand tag's black square: the URDF's tag plate (the visual mesh scale of
    ``hand_tag_link``, a unit quad) times the black fraction of a tag36h11 plate."""
    from robocog.perception.tags import BLACK_FRACTION

    root = ET.fromstring(Path(urdf_path).read_text(encoding="utf-8"))
    for link in root.iter("link"):
        if link.get("name") != HAND_TAG_LINK:
            continue
        mesh = link.find("visual/geometry/mesh")
        if mesh is not None and mesh.get("scale"):
            return float(mesh.get("scale", "").split()[0]) * BLACK_FRACTION
    raise ValueError(f"{urdf_path}: no visual mesh with a scale on link {HAND_TAG_LINK!r}")
