"""The layout shows the architecture, and no import runs back up it.

* ``robocog/<subsystem>/`` (localization, navigation, arm, perception): synchronous, pure
  algorithms; they import numpy & co., each other and the shared leaves
  (``robocog/geometry.py``, ``atomic.py``, ``messages.py``, ``urdf.py``), never pybullet,
  asyncio, ``actors/``, ``sim/``, ``web/``, ``blackboard/`` or a top-level robocog module.
* ``actors/``: thin; never pybullet, ``sim/``, ``web/``, ``robocog.app`` or the CLI, and of
  the runtime only ``Actor`` and ``ActorContext`` (plus ``READ_TRUTH`` for evaluation).
* ``blackboard/``: the store, importing no project package.
* pybullet only in ``sim/``.
* No code outside the runtime and the store reaches into their internals (``_board``,
  ``_runtime``, ``_entries``, ``_slots``, ...).
* Modules stay under about 500 lines unless their docstring says why (``Long:``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SUBSYSTEMS = ("localization", "navigation", "arm", "perception", "mapping")
SHARED_LEAVES = {"robocog.geometry", "robocog.atomic", "robocog.messages", "robocog.urdf"}
INTERNALS = {"_board", "_runtime", "_entries", "_slots", "_access", "_tree", "_switch", "_grants"}
RUNTIME_PUBLIC = {"Actor", "ActorContext", "READ_TRUTH"}
MAX_LINES = 500


def modules(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


def imports(path: Path) -> list[tuple[str, set[str]]]:
    """(module, names) for every import in the file, including ones inside functions."""
    found: list[tuple[str, set[str]]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(alias.name, set()) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.module, {alias.name for alias in node.names}))
    return found


def under(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


@pytest.mark.parametrize("subsystem", SUBSYSTEMS)
def test_subsystems_import_no_simulator_runtime_actor_web_or_top_module(subsystem: str) -> None:
    bad = []
    for path in modules(f"robocog/{subsystem}"):
        for module, _ in imports(path):
            top_level_robocog = under(module, "robocog") and not (
                under(module, *(f"robocog.{s}" for s in SUBSYSTEMS)) or module in SHARED_LEAVES
            )
            if top_level_robocog or under(
                module, "pybullet", "asyncio", "actors", "sim", "web", "blackboard"
            ):
                bad.append(f"{rel(path)} imports {module}")
    assert not bad, bad


def test_shared_leaves_import_no_project_module_but_each_other() -> None:
    for name in SHARED_LEAVES:
        path = ROOT / (name.replace(".", "/") + ".py")
        for module, _ in imports(path):
            assert not under(module, "robocog", "actors", "sim", "web", "blackboard") or (
                module in SHARED_LEAVES
            ), f"{rel(path)} imports {module}"


def test_actors_reach_neither_the_simulator_nor_the_runtime_internals() -> None:
    bad = []
    for path in modules("actors"):
        if path.name == "runtime.py":
            continue
        for module, names in imports(path):
            if under(module, "pybullet", "sim", "web", "robocog.app", "robocog.__main__"):
                bad.append(f"{rel(path)} imports {module}")
            if module == "actors.runtime" and not names <= RUNTIME_PUBLIC:
                bad.append(f"{rel(path)} imports {sorted(names - RUNTIME_PUBLIC)} from the runtime")
    assert not bad, bad


def test_the_store_imports_no_project_package() -> None:
    for path in modules("blackboard"):
        for module, _ in imports(path):
            assert not under(module, "robocog", "actors", "sim", "web"), f"{rel(path)}: {module}"


def test_pybullet_is_imported_only_by_the_simulator() -> None:
    users = {
        rel(path)
        for folder in ("robocog", "actors", "blackboard", "web", "sim", "benchmarks")
        for path in modules(folder)
        if any(under(module, "pybullet", "pybullet_data") for module, _ in imports(path))
    }
    assert users and all(user.startswith("sim/") for user in users), users


def test_no_code_reaches_into_the_store_or_the_runtime() -> None:
    allowed = {"blackboard/store.py", "blackboard/access.py", "actors/runtime.py"}
    bad = []
    for folder in ("robocog", "actors", "sim", "web"):
        for path in modules(folder):
            if rel(path) in allowed:
                continue
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if (
                    isinstance(node, ast.Attribute)
                    and node.attr in INTERNALS
                    and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
                ):
                    bad.append(f"{rel(path)}:{node.lineno} .{node.attr}")
    assert not bad, bad


def test_modules_are_short_or_say_why() -> None:
    long = []
    for folder in ("robocog", "actors", "sim", "blackboard"):
        for path in modules(folder):
            lines = path.read_text(encoding="utf-8").count("\n")
            docstring = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
            if lines > MAX_LINES and "Long:" not in docstring:
                long.append(f"{rel(path)} ({lines} lines)")
    assert not long, f"split these or say why in the docstring ('Long: ...'): {long}"


def test_no_docstring_cites_a_design_document_outside_the_repo() -> None:
    cited = [
        rel(path)
        for folder in ("robocog", "actors", "sim", "blackboard", "web", "tests", "benchmarks")
        for path in modules(folder)
        if "DESIGN" in path.read_text(encoding="utf-8").replace("test_no_docstring_cites", "")
        and path.name != "test_layout.py"
    ]
    assert not cited, cited


def test_the_readme_layout_table_matches_the_code() -> None:
    import re

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme[readme.index("## How it is built") :]
    section = section[: section.index("**What the robot knows")]
    rows = [line for line in section.splitlines() if line.startswith("| `")]
    named: set[str] = set()
    for row in rows:
        first, what = row.split("|")[1], row.split("|")[2]
        paths = re.findall(r"`([^`]+)`", first)
        folder = paths[0].rsplit("/", 1)[0] + "/" if "/" in paths[0].rstrip("/") else ""
        for path in paths:
            full = path if "/" in path or path.endswith("/") else folder + path
            assert (ROOT / full).exists(), f"README layout names {full}, which does not exist"
            named.add(full.rstrip("/"))
        for module in re.findall(r"`([a-z_]+)\.py`", what):
            base = paths[0].rstrip("/")
            assert (ROOT / base / f"{module}.py").exists(), f"{base}/{module}.py"
            named.add(f"{base}/{module}.py")
    for package in ("blackboard", "actors", "sim", "web", "scenarios", "tests", "benchmarks"):
        assert package in named, f"README layout table lacks {package}/"
    for path in sorted((ROOT / "robocog").iterdir()):
        if path.name.startswith("__") and path.name != "__main__.py":
            continue
        if path.suffix == ".py" or (path.is_dir() and (path / "__init__.py").exists()):
            assert f"robocog/{path.name}" in named, f"README layout table lacks robocog/{path.name}"
    for subsystem in SUBSYSTEMS:
        for path in modules(f"robocog/{subsystem}"):
            if path.name != "__init__.py":
                assert rel(path) in named, f"README layout table lacks {rel(path)}"
    for path in modules("sim"):
        if path.name != "__init__.py":
            assert rel(path) in named, f"README layout table lacks {rel(path)}"
