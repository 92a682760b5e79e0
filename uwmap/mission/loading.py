"""Loading a mission from TOML, ``--set`` overrides, and one-line errors naming the key.

A mission file sets any field; ``--set key.path=value`` overrides one after loading
(list items by index: ``robots.0.path.speed_px_per_step=20``).
"""

from __future__ import annotations

import re
import tomllib
import types
import typing
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import BaseModel, ValidationError

from uwmap.common.errors import MissionError
from uwmap.mission.model import Mission

DEFAULT_MISSION = "paper.toml"


def default_mission_path() -> Path:
    """The packaged reference mission (the seed paper's defaults)."""
    return Path(str(resources.files("uwmap.mission") / "files" / DEFAULT_MISSION))


def builtin_missions() -> dict[str, Path]:
    """The packaged missions by name (``paper``, ...): ``--mission NAME`` finds them."""
    folder = default_mission_path().parent
    return {path.stem: path for path in sorted(folder.glob("*.toml"))}


def load_mission(path: str | Path | None = None, overrides: typing.Sequence[str] = ()) -> Mission:
    """Load a mission file (the default one if ``path`` is None) and apply ``key=value``."""
    source = str(path) if path is not None else f"mission {DEFAULT_MISSION}"
    builtin = builtin_missions()
    if path is not None and not Path(path).exists() and str(path) in builtin:
        path = builtin[str(path)]  # a name, not a file: the packaged mission
    path = Path(path) if path is not None else default_mission_path()
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        names = ", ".join(builtin)
        raise MissionError(
            f"{source}: no such mission file (nor a built-in mission: {names})"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(f"{source}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{source}: not valid TOML: {exc}") from None
    for override in overrides:
        apply_override(data, override)
    return validate_mission(data, source=source)


def validate_mission(data: dict[str, Any], source: str = "mission") -> Mission:
    """Validate a mission tree; a problem becomes one MissionError line naming the key."""
    try:
        return Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionError(f"{source}: {describe_validation_error(exc)}") from None


def apply_override(data: dict[str, Any], override: str) -> None:
    """Apply one ``dotted.key=value`` override in place; the value is read as TOML."""
    key, sep, raw = override.partition("=")
    key = key.strip()
    if not sep or not re.fullmatch(r"[A-Za-z0-9_]+(\.[A-Za-z0-9_]+)*", key):
        raise MissionError(f"--set {override!r}: expected key.path=value")
    parts = key.split(".")
    node: Any = data
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = ".".join(parts[: depth + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise MissionError(f"--set {key}: {where} is not an index below {len(node)}")
            index: int | str = int(part)
        elif isinstance(node, dict):
            index = part
        else:
            raise MissionError(f"--set {key}: {'.'.join(parts[:depth])} has no sub-keys")
        if last:
            node[index] = _parse_value(raw.strip())
        else:
            if isinstance(node, dict) and part not in node:
                node[part] = {}
            node = node[index]


def _parse_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"value = {raw}")["value"]
    except tomllib.TOMLDecodeError:
        return raw  # a bare word is a string: --set strategy.name=full


def mission_to_toml(mission: Mission) -> str:
    """The mission as TOML, exactly as it would be used (unset optional values left out)."""
    return tomli_w.dumps(mission.model_dump(mode="json", exclude_none=True))


def describe_validation_error(exc: ValidationError) -> str:
    """One line for the first problem: the dotted key, what is wrong, what is allowed."""
    error = exc.errors()[0]
    loc = [part for part in error["loc"] if not _is_union_tag(part)]
    key = ".".join(str(part) for part in loc) or "mission"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    if error["type"] == "extra_forbidden":
        allowed = _allowed_keys(loc[:-1])
        hint = f"; allowed: {', '.join(allowed)}" if allowed else ""
        return f"{key}: unknown key{hint}{more}"
    if error["type"] == "missing":
        return f"{key}: required key is missing{more}"
    message = error["msg"].removeprefix("Value error, ")
    got = error.get("input")
    shown = "" if isinstance(got, dict | list) or got is None else f" (got {got!r})"
    return f"{key}: {message}{shown}{more}"


def _is_union_tag(part: object) -> bool:
    # pydantic puts the union member's type name in the location, e.g. 'tuple[float, float]'
    return isinstance(part, str) and ("[" in part or part in {"int", "float", "str", "none"})


def _allowed_keys(loc: list[Any]) -> list[str]:
    model: Any = Mission
    for part in loc:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part) if isinstance(model, type) else None
        if field is None:
            return []
        model = _model_in(field.annotation)
        if model is None:
            return []
    return sorted(model.model_fields) if isinstance(model, type) else []


def _model_in(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is not None:
        for arg in typing.get_args(annotation):
            found = _model_in(arg)
            if found is not None:
                return found
    return None
