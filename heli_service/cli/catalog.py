"""``heli ls``, ``heli tag``, ``heli note``, ``heli rm``, ``heli prune``: the lab's runs as a
catalog (:mod:`heli_service.record.catalog`)."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Annotated

import typer

from heli_service.cli.common import JsonOpt, err, fmt, out, say_note
from heli_service.errors import ConfigError

PathsArg = Annotated[
    list[Path] | None,
    typer.Argument(
        help="Recordings folders or .rrd files (default: recordings).", show_default=False
    ),
]
VariantFilter = Annotated[str | None, typer.Option("--variant", help="Only this law's runs.")]
StatusFilter = Annotated[
    str | None, typer.Option("--status", help="Only runs that ended so (completed, tripped, …).")
]
OutcomeFilter = Annotated[
    str | None, typer.Option("--outcome", help="Only tracked, degraded, lost, … runs.")
]
SinceFilter = Annotated[
    str | None,
    typer.Option(
        "--since", help="Only runs started since: 2026-12-20, 2026-12-20T14:00, or 3d, 12h."
    ),
]
PlantFilter = Annotated[
    str | None, typer.Option("--plant", help="Only sim, serial or quanser runs.")
]
TagFilter = Annotated[str | None, typer.Option("--tag", help="Only runs with this tag.")]
InOpt = Annotated[
    list[Path] | None, typer.Option("--in", help="Where the recordings are (default: recordings).")
]


def _paths(paths: list[Path] | None) -> list[Path]:
    return paths or [Path("recordings")]


def _since(text: str | None) -> datetime | None:
    """``--since``: a date or date-time (UTC unless it says), or an age like ``3d``, ``12h``."""
    if text is None:
        return None
    units = {"d": "days", "h": "hours", "m": "minutes"}
    if text[-1:] in units and text[:-1].replace(".", "", 1).isdigit():
        return datetime.now(UTC) - timedelta(**{units[text[-1]]: float(text[:-1])})
    try:
        when = datetime.fromisoformat(text)
    except ValueError:
        raise ConfigError(
            f"--since {text!r}: give a date (2026-12-20), a date-time (2026-12-20T14:00) or an"
            " age (3d, 12h, 30m)"
        ) from None
    return when if when.tzinfo else when.replace(tzinfo=UTC)


def _filters(variant, status, outcome, plant, tag, since, run_ids=()):
    from heli_service.record.catalog import Filters

    return Filters(variant, status, outcome, plant, tag, _since(since), tuple(run_ids))


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000  # type: ignore[assignment]
    return str(n)


def ls(
    paths: PathsArg = None,
    variant: VariantFilter = None,
    status: StatusFilter = None,
    outcome: OutcomeFilter = None,
    since: SinceFilter = None,
    plant: PlantFilter = None,
    tag: TagFilter = None,
    as_json: JsonOpt = False,
) -> None:
    """List the runs of the recordings, newest first: one line each (when, id, law, plant,
    how it ended, duration, settled max|e| per axis, size, tags). Read from each file's
    properties, cached beside them: fast at any count.

    \b
    Examples:
      heli ls
      heli ls --variant ppc --outcome lost --since 3d
      heli ls sweeps/ archive/run.rrd --tag baseline --json
    """
    from rich.markup import escape
    from rich.table import Table

    from heli_service.record.catalog import entries

    found, unreadable = entries(_paths(paths))
    chosen = [e for e in found if _filters(variant, status, outcome, plant, tag, since).keep(e)]
    for line in unreadable:
        err.print(escape(f"warning: {line}"), highlight=False)
    if as_json:
        out.print_json(json.dumps([e.to_json() for e in chosen]))
        return
    table = Table(show_header=True, box=None, pad_edge=False)
    for column in ("started (UTC)", "run id", "law", "plant", "status", "outcome", "s",
                   "samples", "settled |e| θ", "φ [rad]", "size", "tags"):  # fmt: skip
        table.add_column(column, no_wrap=column in ("run id", "started (UTC)"))
    for e in chosen:
        table.add_row(
            e.started_utc[:19].replace("T", " "),
            e.run_id,
            e.label if e.label != e.variant else e.variant,
            e.plant,
            e.status or ("running" if e.in_progress else "not ended"),
            e.outcome,
            fmt(e.duration_s),
            str(e.samples),
            fmt(e.settled_pitch_rad),
            fmt(e.settled_yaw_rad),
            _size(e.size_bytes),
            escape(",".join(e.tags) + (" ✎" if e.note else "")),
        )
    out.print(table)
    out.print(f"{len(chosen)} of {len(found)} runs")


def tag(
    run: Annotated[str, typer.Argument(help="A run id (or its first characters).")],
    tags: Annotated[list[str], typer.Argument(help="Tags to add (words).")],
    paths: InOpt = None,
) -> None:
    """Tag a run (kept beside the recordings in heli-notes.json: the recording is not rewritten).

    \b
    Examples:
      heli tag 20261222T151412Z-ppc baseline
      heli tag 20261222T1514 rig-a before-service --in archive/
    """
    from heli_service.record.catalog import annotate, one_run

    for word in tags:
        if not word or any(c.isspace() or c == "," for c in word):
            raise ConfigError(f"tag {word!r}: a tag is one word (no spaces or commas)")
    entry = one_run(_paths(paths), run)
    annotate(entry, tags=tags)
    out.print(f"{entry.run_id}: tagged {', '.join(tags)}")


def note(
    run: Annotated[str, typer.Argument(help="A run id (or its first characters).")],
    text: Annotated[str, typer.Argument(help="The note (replaces the run's note).")],
    paths: InOpt = None,
) -> None:
    """Write a note on a run (kept beside the recordings, as tags are).

    \b
    Examples:
      heli note 20261222T151412Z-ppc "new pitch motor; yaw belt loose"
      heli ls --json          # the notes are in each run's "note"
    """
    from heli_service.record.catalog import annotate, one_run

    entry = one_run(_paths(paths), run)
    annotate(entry, note=text)
    out.print(f"{entry.run_id}: noted")


DryRunOpt = Annotated[
    bool, typer.Option("--dry-run", help="Say what would be removed, remove nothing.")
]


def _remove(chosen, every, dry_run: bool) -> None:
    from rich.markup import escape

    from heli_service.record.catalog import removable

    remove, kept = removable(chosen, every)
    for line in kept:
        say_note(line)
    for path in remove:
        if not dry_run:
            path.unlink(missing_ok=True)
        out.print(escape(f"{'would remove' if dry_run else 'removed'} {path}"), highlight=False)
    if not remove:
        out.print("nothing to remove")


def rm(
    runs: Annotated[list[str], typer.Argument(help="Run ids (or their first characters).")],
    paths: InOpt = None,
    dry_run: DryRunOpt = False,
) -> None:
    """Remove the recordings of runs (never one a run is still writing).

    \b
    Examples:
      heli rm 20261222T151412Z-ppc --dry-run
      heli rm 20261222T151412Z-ppc 20261222T1520
    """
    from heli_service.record.catalog import entries, one_run

    where = _paths(paths)
    chosen = [one_run(where, run) for run in runs]
    _remove(chosen, entries(where)[0], dry_run)


def prune(
    paths: PathsArg = None,
    variant: VariantFilter = None,
    status: StatusFilter = None,
    outcome: OutcomeFilter = None,
    since: SinceFilter = None,
    plant: PlantFilter = None,
    tag: TagFilter = None,
    older_than: Annotated[
        str | None,
        typer.Option("--older-than", help="Only runs started before this age: 30d, 12h."),
    ] = None,
    dry_run: DryRunOpt = False,
) -> None:
    """Remove every run the filters choose (at least one filter; --dry-run first). Never a
    recording a run is still writing, nor a comparison that holds runs not chosen.

    \b
    Examples:
      heli prune --status failed --dry-run
      heli prune --older-than 30d --plant sim
    """
    from heli_service.record.catalog import entries

    given = (variant, status, outcome, since, plant, tag, older_than)
    if all(value is None for value in given):
        raise ConfigError(
            "heli prune needs a filter (--status, --older-than, …); heli rm names runs"
        )
    every, _ = entries(_paths(paths))
    keep = _filters(variant, status, outcome, plant, tag, since)
    before = _since(older_than) if older_than else None
    chosen = [
        e
        for e in every
        if keep.keep(e) and (before is None or datetime.fromisoformat(e.started_utc) < before)
    ]
    _remove(chosen, every, dry_run)
