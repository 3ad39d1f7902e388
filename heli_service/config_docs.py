"""Every config key documented once: its dotted name, default, the form a user writes its
value in, and its meaning with units, read from the ``#:`` comments of the config's sections
(or of the typed parameters they build); the effective config as commented TOML; the hint a
bad ``--set`` gets. ``heli config show/keys`` and ``heli laws`` print them.
"""

from __future__ import annotations

import dataclasses
import inspect
import io
import re
import tokenize
import types
import typing
from typing import Annotated, Any, Literal

from pydantic import BaseModel

from heli_service import config as config_mod


def attribute_docs(cls: type) -> dict[str, str]:
    """The ``#:`` comment of each field of the dataclass ``cls``: on the field's line, or on
    the lines just above it (as Sphinx reads them)."""
    source = inspect.getsource(cls)
    docs: dict[str, str] = {}
    pending: list[str] = []
    lines = source.splitlines()
    comments: dict[int, str] = {}
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT and token.string.startswith("#:"):
            comments[token.start[0]] = token.string[2:].strip()
    field = re.compile(r"^\s{4}(\w+)\s*:")
    for number, line in enumerate(lines, start=1):
        stripped = line.strip()
        if stripped.startswith("#:"):
            pending.append(comments.get(number, stripped[2:].strip()))
            continue
        match = field.match(line)
        if match:
            doc = comments.get(number)
            docs[match.group(1)] = " ".join([*pending, doc] if doc else pending)
        if stripped and not stripped.startswith("#"):
            pending = []
    return docs


@dataclasses.dataclass(frozen=True, slots=True)
class Key:
    """One config key."""

    key: str  #: dotted, as ``--set`` takes it
    default: Any  #: None: unset (derived, or off)
    form: str  #: what a value looks like, as a user writes it in TOML
    doc: str  #: its meaning, with units


def _doc_sources() -> dict[type, tuple[type, ...]]:
    """Where a section's keys are documented when not in the section itself: the typed
    parameters it builds."""
    from drivers.base import SerialLink
    from drivers.calibration import EncoderCalibration
    from drivers.quanser import QuanserCard
    from drivers.sim import Realism
    from heli_service.core.baselines import LqrIParams, PidParams
    from heli_service.core.controller import ClassicFunnel, ControllerParams
    from heli_service.core.model import HeliParams
    from heli_service.core.reference import Sine, Steps

    c = config_mod
    return {
        c.ControllerConfig: (ControllerParams,),
        c.ModelParams: (HeliParams,),
        c.ModelScale: (HeliParams,),
        c.RealismConfig: (Realism,),
        c.CalibrationConfig: (EncoderCalibration,),
        c.SerialConfig: (SerialLink,),
        c.QuanserConfig: (QuanserCard,),
        c.ClassicConfig: (ClassicFunnel,),
        c.LqrIConfig: (LqrIParams,),
        c.PidConfig: (PidParams,),
        c.ReferenceConfig: (Sine, Steps),
    }


def _section(annotation: Any) -> type[BaseModel] | None:
    """The config section a field holds (also when it may be unset), else None."""
    for candidate in (annotation, *typing.get_args(annotation)):
        if isinstance(candidate, type) and issubclass(candidate, BaseModel):
            return candidate
    return None


def value_form(annotation: Any) -> str:
    """How a value of ``annotation`` is written: ``number``, ``[pitch, yaw]``, ``true|false``,
    ``"sine"|"steps"``, ``[number, …]``."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is Annotated:
        return value_form(args[0])
    if origin in (typing.Union, types.UnionType):
        forms = [value_form(a) for a in args if a is not type(None)]
        return " | ".join(dict.fromkeys(forms)) + (" (or unset)" if type(None) in args else "")
    if origin is Literal:
        return "|".join(f'"{a}"' if isinstance(a, str) else str(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is not Ellipsis:
            return "[pitch, yaw]"
        if len(args) == 2:
            return f"[{value_form(args[0])}, …]"
        return "[" + ", ".join(value_form(a) for a in args) + "]"
    if origin is list:
        return f"[{value_form(args[0])}, …]"
    if origin is dict:
        return "a table"
    if annotation is bool:
        return "true|false"
    if annotation is int:
        return "integer"
    if annotation is float:
        return "number"
    if annotation is str:
        return "text"
    if isinstance(annotation, type) and issubclass(annotation, str):  # a StrEnum
        members = [f'"{m}"' for m in getattr(annotation, "__members__", {}).values()]
        return "|".join(members) if members else "text"
    return "a law's name" if annotation is config_mod.LawName else "text"


def every_key(section: type[BaseModel] = config_mod.Config, prefix: str = "") -> list[Key]:
    """Every leaf key of ``section``, in the order the sections declare them."""
    sources = _doc_sources()
    docs: dict[str, str] = {}
    for source in (*sources.get(section, ()), section):  # the section's own words win
        docs.update({k: v for k, v in attribute_docs(source).items() if v})
    keys: list[Key] = []
    defaults = section()
    for name, field in section.model_fields.items():
        nested = _section(field.annotation)
        if nested is not None:
            keys.extend(every_key(nested, f"{prefix}{name}."))
            continue
        default = getattr(defaults, name)
        if isinstance(default, tuple):
            default = list(default)
        form = value_form(field.annotation).replace("[pitch, yaw]", "[min, max]")
        form = form if section is config_mod.LimitsConfig else value_form(field.annotation)
        doc = docs.get(name, "")
        if section is config_mod.ModelScale:  # a factor on the parameter, not the parameter
            doc = f"factor on plant.params.{name} ({doc.split(' [')[0]}), 1: as given"
        keys.append(Key(prefix + name, default, form, doc))
    return keys


def set_hint(key: str) -> str | None:
    """What a ``--set`` of ``key`` takes, with an example (its default), or the keys it may
    have meant: the second half of a bad ``--set``'s one line."""
    import difflib

    known = {k.key: k for k in every_key()}
    found = known.get(key)
    if found is not None:
        if found.default is None:
            return f"{key} takes {found.form}"
        example = shown(found.default).replace(" ", "")
        given = f"'{key}={example}'" if isinstance(found.default, str) else f"{key}={example}"
        return f"{key} takes {found.form}, e.g. --set {given}"
    close = difflib.get_close_matches(key, known, n=3, cutoff=0.6)
    section = key.rsplit(".", 1)[0]
    if close:
        return f"did you mean {' or '.join(close)}? (heli config keys {section})"
    return f"heli config keys {section} lists that section's keys" if "." in key else None


def _toml_value(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_toml_value(v) for v in value]
    if isinstance(value, str):
        return str(value)  # a StrEnum as its text
    return value


def effective_toml(cfg: config_mod.Config) -> str:
    """The whole config ``cfg`` as TOML, each key with its meaning and, where it differs, its
    default in a comment; an unset key as a commented line."""
    import tomlkit

    document = tomlkit.document()
    data = cfg.model_dump(mode="json")
    tables: dict[str, Any] = {}
    for key in every_key():
        *path, leaf = key.key.split(".")
        value: Any = data
        for depth, part in enumerate(key.key.split(".")):
            if value is None and 1 <= depth <= len(path):  # an unset section: in its parent
                path, leaf = path[: depth - 1], key.key  # the whole key: no table of its own
                break
            value = value.get(part) if isinstance(value, dict) else None
        table_name = ".".join(path)
        if table_name not in tables:
            table = tomlkit.table()
            tables[table_name] = table
            parent = document
            for depth, part in enumerate(path):
                name = ".".join(path[: depth + 1])
                if name not in tables:
                    tables[name] = tomlkit.table()
                if part not in parent:
                    parent.add(part, tables[name] if name != table_name else table)
                parent = tables[name]
        table = tables[table_name]
        note = key.doc
        if _toml_value(value) != _toml_value(key.default):
            note = f"{note} (default {shown(key.default)})".strip()
        if value is None or value == {}:
            table.add(tomlkit.comment(f"{leaf} = {key.form}: {note or 'unset'}"))
            continue
        item = tomlkit.item(_toml_value(value))
        if note:
            item.comment(note.replace("\n", " "))
        table.add(leaf, item)
    return tomlkit.dumps(document)


def shown(value: Any) -> str:
    """A value as TOML writes it (``unset`` for none)."""
    if value is None:
        return "unset"
    import tomlkit

    return tomlkit.item(_toml_value(value)).as_string()
