"""``heli laws``: the laws a run can take, with their parameters (config key, default, units
and meaning, read from the ``#:`` comments of their parameter dataclasses, where they are
documented once)."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
from typing import Annotated, Any

import typer

from heli_service.cli.common import err, out
from heli_service.config_docs import attribute_docs
from heli_service.errors import ConfigError

#: a law's parameters: (config section, parameter dataclass, fields that are not its own)
_SEED_OWN_SKIP = {"model", "classic", "lqr_i", "pid", "variant", "rbf_seed", "u_max"}


def _parameters(variant: str) -> list[tuple[str, Any, str]]:
    """(config key, default, doc) of each parameter of the law ``variant``."""
    from heli_service.core.baselines import LqrIParams, PidParams
    from heli_service.core.controller import ClassicFunnel, ControllerParams
    from heli_service.core.laws import law_of

    law = law_of(variant)
    sections: list[tuple[str, type, set[str]]]
    if law.params == "law":  # a plug-in's
        from heli_service import plugin

        own_params = plugin.find(variant).params
        sections = [] if own_params is None else [("controller.law", own_params, set())]
    elif law.params in ("lqr_i", "pid"):
        own: type = LqrIParams if law.params == "lqr_i" else PidParams
        sections = [(f"controller.{law.params}", own, set())]
    else:
        sections = [("controller", ControllerParams, _SEED_OWN_SKIP)]
        if law.params == "classic":
            sections.append(("controller.classic", ClassicFunnel, set()))
    rows = []
    for prefix, cls, skip in sections:
        docs = attribute_docs(cls)
        for field in dataclasses.fields(cls):
            if field.name in skip:
                continue
            default = field.default if field.default is not dataclasses.MISSING else None
            rows.append((f"{prefix}.{field.name}", default, docs.get(field.name, "")))
    return rows


def laws(
    name: Annotated[
        str | None, typer.Argument(help="A law's name: its whole doc and its parameters.")
    ] = None,
) -> None:
    """The control laws a run can take (--variant NAME), each with its parameters: the
    built-in ones and every plug-in an installed package names (entry points
    heli_service.laws).

    \b
    Examples:
      heli laws                 # every law and its parameters
      heli laws lqr_i           # one law's whole doc
      heli run --variant pid --set controller.pid.kp=[25,60]
    """
    from rich.markup import escape
    from rich.table import Table

    from heli_service import plugin
    from heli_service.core.laws import LAWS, law_of

    every = [*LAWS.values()]
    broken: list[str] = []
    for installed in sorted(plugin.installed()):
        if name not in (None, installed):
            continue
        try:  # an installed package's law that does not load is said, not fatal
            every.append(law_of(plugin.find(installed).name))
        except ConfigError as exc:
            broken.append(f"{installed}: not loadable: {exc}")
    if name is not None and name not in {str(law.name) for law in every}:
        if broken:
            raise ConfigError(broken[0])
        known = ", ".join(str(law.name) for law in every)
        raise ConfigError(f"no law named {name!r}; the laws are: {known} (see `heli laws`)")
    chosen = [law for law in every if name in (None, str(law.name))]
    for law in chosen:
        origin = ""
        if law.name not in LAWS:
            found = plugin.find(str(law.name))
            checked = "; it checks its start" if found.start_check is not None else ""
            signals = ", ".join(f"{n} [{u}]" for n, u in found.signals)
            recorded = f"; its own signals: {signals}" if signals else ""
            origin = f" [from {found.origin}{checked}{recorded}]"
        out.print(
            escape(f"{law.name}: {law.doc}" + ("" if law.funnel else " (no funnel)") + origin)
        )
        if name is not None:
            module = importlib.import_module(law.doc_module)
            out.print(escape(inspect.cleandoc(module.__doc__ or "")), highlight=False)
        table = Table(title=None, show_header=True, box=None, pad_edge=False)
        for column in ("key", "default", "meaning [units]"):
            table.add_column(column)
        for key, default, doc in _parameters(str(law.name)):
            shown = repr(default) if default is not None else "—"
            table.add_row(key, escape(shown), escape(doc))  # "[s]" is a unit, not markup
        out.print(table)
        out.print("")
    for line in broken:
        err.print(escape(line), highlight=False)
