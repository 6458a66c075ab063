"""The README's scenario key table says what the scenario models accept, key for key.

Failure messages name the section and the key, and whether the README or the model lacks
it, so that a merge that adds a key on one side only is fixed in a minute.
"""

from __future__ import annotations

import re
import types
import typing
from pathlib import Path

from pydantic import BaseModel

from robocog.scenario import Scenario

README = Path(__file__).resolve().parent.parent / "README.md"


def _models(annotation: object) -> list[type[BaseModel]]:
    """The pydantic models inside an annotation (Optional, Annotated, list, tuple, union)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    found: list[type[BaseModel]] = []
    for arg in typing.get_args(annotation):
        found.extend(m for m in _models(arg) if m not in found)
    return found


def _kind(model: type[BaseModel]) -> str | None:
    field = model.model_fields.get("kind")
    if field is None:
        return None
    values = typing.get_args(field.annotation)
    return str(values[0]) if values else None


def model_sections() -> dict[str, tuple[set[str], set[str], str]]:
    """section -> (its plain keys, its sub-model keys, model name)."""
    sections: dict[str, tuple[set[str], set[str], str]] = {}

    def walk(model: type[BaseModel], path: str) -> None:
        plain, nested = set(), set()
        sections[path] = (plain, nested, model.__name__)
        for name, field in model.model_fields.items():
            key = field.alias or name
            inner = _models(field.annotation)
            child = f"{path}.{key}" if path else key
            if not inner:
                plain.add(key)
                continue
            nested.add(key)
            if len(inner) > 1 or _kind(inner[0]) is not None:
                for member in inner:
                    walk(member, f"{child}[{_kind(member)}]")
            else:
                walk(inner[0], child)

    walk(Scenario, "")
    return sections


def readme_sections() -> dict[str, set[str]]:
    text = README.read_text(encoding="utf-8")
    table = text.split("## Scenarios", 1)[1].split("\n## ", 1)[0]
    sections: dict[str, set[str]] = {}
    for line in table.splitlines():
        if not line.startswith("| `"):
            continue
        first = line.split("|")[1]
        section = ""
        for token in re.findall(r"`([^`]*)`", first):
            header = re.fullmatch(r"\[\[?([\w.]+)\]\]?", token.strip())
            if header:
                section = header.group(1)
                continue
            kind = re.fullmatch(r'kind\s*=\s*"(\w+)"', token.strip())
            if kind:
                section = f"{section}[{kind.group(1)}]"
                sections.setdefault(section, set()).add("kind")
                continue
            key = re.match(r"\s*(\w+)", token)
            if key is None:
                continue
            sections.setdefault(section, set()).add(key.group(1))
            inline = re.search(r"\{([^}]*)\}", token)
            if inline:
                inner = {k.strip() for k in inline.group(1).split(",") if k.strip()}
                sections.setdefault(f"{section}.{key.group(1)}", set()).update(inner)
    return sections


def _name(section: str) -> str:
    return f"[{section}]" if section else "the top level"


def test_the_readme_scenario_key_table_matches_the_models() -> None:
    models = model_sections()
    readme = readme_sections()
    problems = []
    for section, (plain, nested, model) in models.items():
        listed = readme.get(section, set())
        for key in sorted(plain - listed):
            problems.append(f"README lacks key `{key}` in {_name(section)} (model {model})")
        for key in sorted(listed - plain - nested):
            problems.append(f"README lists `{key}` in {_name(section)}, "
                            f"but model {model} has no such key")
    for section in sorted(set(readme) - set(models)):
        problems.append(f"README has a row for {_name(section)}, which no model defines")
    assert not problems, "README scenario key table vs robocog/scenario.py:\n  " + "\n  ".join(
        problems)
