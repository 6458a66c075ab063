"""Where the arm grid G_A lives on disk, and what happens when the file is missing or bad.

The paper (2.4) samples the arm's working volume once; :mod:`robocog.arm.grid` knows the grid
and its file format, this module decides *where* and *what to do* (as
:mod:`robocog.navigation.roadmap_store` does for the base roadmap):

- The folder is ``--data-dir``, by default the user's data directory (the base roadmap's).
- The file is named by the grid's key: ``armgrid-<key>.npz``, where the key hashes the URDF
  text, the arm's joints and tip and the grid layout (:func:`robocog.arm.grid.arm_grid_key`),
  so another robot or another resolution never reads this file.
- A missing file is normal: the grid is built (with a progress callback) and saved. A corrupt
  file, or one whose key does not match, is *refused*: :class:`ArmGridRefused` names the file
  and says how to recover; the file is left exactly as it was.

``python -m robocog armgrid build`` and the arm actor both go through :class:`ArmGridStore`.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from robocog.arm.grid import (
    ArmGrid,
    ArmGridConfig,
    ArmGridCorrupt,
    ArmGridError,
    ArmGridMismatch,
    ArmGridMissing,
    Progress,
    arm_grid_key,
    build_grid,
)
from robocog.arm.kinematics import ArmKinematics
from robocog.atomic import remove_stale_temps

KEY_CHARS = 16  # of the hex key, in the file name


def grid_config(spec: Any) -> ArmGridConfig:
    """The grid layout a scenario's ``[arm.grid]`` asks for (the rest at its defaults).

    ``spec`` has ``lower``, ``upper`` (metres, ``base_link``) and ``resolution`` (metres)."""
    return ArmGridConfig(lower=spec.lower, upper=spec.upper, resolution=spec.resolution)


class ArmGridRefused(ArmGridError):
    """The stored grid exists but cannot be used; the message says how to recover."""


@dataclass(frozen=True)
class LoadedArmGrid:
    """A grid ready to plan on. origin: ``"loaded"`` from ``path`` or ``"built"`` now."""

    grid: ArmGrid
    path: Path
    origin: str
    message: str


class ArmGridStore:
    """Loads, builds and saves the grid of one arm and grid layout in one folder."""

    def __init__(
        self, kinematics: ArmKinematics, config: ArmGridConfig, data_dir: str | os.PathLike[str]
    ) -> None:
        self.kinematics = kinematics
        self.config = config
        self.data_dir = Path(data_dir)
        self.key = arm_grid_key(kinematics, config)
        self.path = self.data_dir / f"armgrid-{self.key[:KEY_CHARS]}.npz"

    def load(self) -> ArmGrid:
        """The stored grid; raises ArmGridMissing, or ArmGridRefused for a bad file.

        Temporary files a killed writer left are removed first."""
        remove_stale_temps(self.path)
        try:
            return ArmGrid.load(self.path, self.key, kinematics=self.kinematics)
        except ArmGridMissing:
            raise
        except (ArmGridCorrupt, ArmGridMismatch) as error:
            raise ArmGridRefused(self.refusal(error)) from error

    def build(self, progress: Progress | None = None) -> ArmGrid:
        """Build the grid now and save it (atomically); returns it."""
        grid = build_grid(self.kinematics, self.config, progress)
        self.save(grid)
        return grid

    def load_or_build(self, progress: Progress | None = None) -> LoadedArmGrid:
        """The stored grid, or a new one built and saved when there is none."""
        try:
            grid = self.load()
        except ArmGridMissing:
            pass
        else:
            stats = grid.stats()
            return LoadedArmGrid(
                grid,
                self.path,
                "loaded",
                f"loaded arm grid {self.path} ({stats['covered_cells']}/{stats['cells']} cells, "
                f"{stats['configurations']} configurations, {stats['corrections']} corrections)",
            )
        began = time.perf_counter()
        grid = self.build(progress)
        stats = grid.stats()
        return LoadedArmGrid(
            grid,
            self.path,
            "built",
            f"no stored arm grid at {self.path}; built one in {time.perf_counter() - began:.1f} s "
            f"(coverage {stats['coverage'] * 100:.0f} %, {stats['configurations']} "
            f"configurations) and saved it",
        )

    def save(self, grid: ArmGrid) -> None:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        grid.save(self.path)

    def refusal(self, error: ArmGridError) -> str:
        return (
            f"refusing the stored arm grid: {error}. The file was left untouched; delete it to "
            f"build a new grid (python -m robocog armgrid build), or pass another --data-dir"
        )


class ProgressBar:
    """A one-line progress bar on a stream: ``cells [#####.....]  52 %  640/1232``.

    On a terminal the line is redrawn in place; otherwise a line is printed every 10 %.
    """

    def __init__(self, stream: TextIO, width: int = 30) -> None:
        self.stream = stream
        self.width = width
        self.tty = stream.isatty()
        self._last: tuple[str, int] | None = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        fraction = done / max(total, 1)
        step = int(fraction * (100 if self.tty else 10))
        if self._last == (stage, step) and done != total:
            return
        self._last = (stage, step)
        filled = round(fraction * self.width)
        line = (
            f"{stage:5s} [{'#' * filled}{'.' * (self.width - filled)}] {fraction * 100:5.1f} %  "
            f"{done}/{total}"
        )
        if self.tty:
            self.stream.write("\r" + line + ("\n" if done == total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def build_command(
    urdf_path: str | os.PathLike[str],
    config: ArmGridConfig,
    data_dir: str | os.PathLike[str],
    stream: TextIO,
) -> Path:
    """``python -m robocog armgrid build``: build the grid with a progress bar, save it, and
    print its numbers (coverage, build time, file); returns the file."""
    kinematics = ArmKinematics(Path(urdf_path))
    store = ArmGridStore(kinematics, config, data_dir)
    shape = config.shape()
    stream.write(
        f"building the arm grid for {urdf_path}: {shape[0]}x{shape[1]}x{shape[2]} cells of "
        f"{config.resolution:g} m over x {config.lower[0]:g}..{config.upper[0]:g}, "
        f"y {config.lower[1]:g}..{config.upper[1]:g}, z {config.lower[2]:g}..{config.upper[2]:g} m\n"
    )
    grid = store.build(ProgressBar(stream))
    stats = grid.stats()
    stream.write(
        f"built in {stats['build_time_s']:.1f} s: coverage {stats['coverage'] * 100:.1f} % "
        f"({stats['covered_cells']}/{stats['cells']} cells), {stats['configurations']} "
        f"configurations, {stats['edges']} edges, {stats['components']} components\n"
        f"saved {store.path}\n"
    )
    stream.flush()
    return store.path
