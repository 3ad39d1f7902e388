"""``heli config show`` and ``heli config keys``: every config key with its value, default,
the form a user writes it in, and its meaning with units (:mod:`heli_service.config_docs`).
"""

from __future__ import annotations

from typing import Annotated

import typer

from heli_service.cli.common import ConfigOpt, SetOpt, experiment_config, out
from heli_service.config_docs import effective_toml, every_key, shown
from heli_service.errors import ConfigError

config_app = typer.Typer(
    help="The configuration: every key, its value and default, its units and meaning.",
    no_args_is_help=True,
    rich_markup_mode=None,
)


@config_app.command("show")
def show(config_file: ConfigOpt = None, set_: SetOpt = None) -> None:
    """The whole effective config as TOML (the file and --set applied), every key with its
    meaning and units; where a value is not the default, the default too.

    \b
    Examples:
      heli config show
      heli config show --config tests/data/mismatch.toml --set run.duration_s=5
      heli config show > my_run.toml      # a file to edit, then: heli run --config my_run.toml
    """
    cfg = experiment_config(config_file, set_)
    print(effective_toml(cfg), end="")


@config_app.command("keys")
def keys(
    prefix: Annotated[
        str | None, typer.Argument(help="Only keys that start with this, e.g. controller.lqr_i")
    ] = None,
) -> None:
    """Config keys with their default, the form of a value and their meaning.

    \b
    Examples:
      heli config keys                 # every key
      heli config keys controller.k    # k1, k2, k_m
      heli config keys plant.realism
    """
    from rich.markup import escape
    from rich.table import Table

    chosen = [k for k in every_key() if prefix is None or k.key.startswith(prefix)]
    if not chosen:
        raise ConfigError(
            f"no config key starts with {prefix!r}; the sections are: "
            + ", ".join(dict.fromkeys(k.key.split(".")[0] for k in every_key()))
        )
    table = Table(show_header=True, box=None, pad_edge=False)
    for column in ("key", "default", "value", "meaning [units]"):
        table.add_column(column)
    for key in chosen:
        table.add_row(key.key, escape(shown(key.default)), escape(key.form), escape(key.doc))
    out.print(table)
