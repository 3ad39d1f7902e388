"""The lab's runs as a catalog (``heli ls``, ``heli tag``, ``heli note``, ``heli rm``,
``heli prune``): one entry per run of the recordings in a folder, read from each file's
properties only (its identity, config and recorded end, ~20 ms for a 20 s run's 9 MB), never
its rows.

Two files beside the recordings, both JSON:

* :data:`INDEX_FILE` caches each recording's entries under its name, size and mtime: a file
  that has not changed is not read again (a thousand runs list in milliseconds). It is only a
  cache: delete it and the next ``heli ls`` rebuilds it.
* :data:`NOTES_FILE` keeps the tags and notes by run id. They are the lab's own words, not the
  run's record: the recording stays as the run wrote it (a file a run closed is never
  rewritten), and a renamed or moved recording keeps its tags wherever its notes file goes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from heli_service.errors import ConfigError, RecordingError

INDEX_FILE = ".heli-index.json"
NOTES_FILE = "heli-notes.json"
#: a recording a run is still writing (or never closed): listed, never removed
PARTIAL_SUFFIX = ".partial"


@dataclass(frozen=True, slots=True)
class Entry:
    """One run of the catalog."""

    path: str  #: its recording
    run_id: str
    label: str  #: its label in a comparison, else its law's name
    started_utc: str  #: ISO 8601
    variant: str  #: the law
    plant: str
    status: str  #: how it ended ("" : not ended, e.g. a run in progress)
    outcome: str
    duration_s: float  #: the samples it took × Ts [s]
    samples: int
    settled_pitch_rad: float | None  #: settled max|e| on pitch [rad]
    settled_yaw_rad: float | None
    size_bytes: int  #: of the whole recording (a comparison's runs share it)
    in_progress: bool  #: a .partial: a run still writing it, or one that never closed it
    tags: tuple[str, ...] = ()
    note: str = ""

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "tags": list(self.tags)}


@dataclass
class Filters:
    """What ``heli ls`` / ``heli prune`` keep: every given filter must hold."""

    variant: str | None = None
    status: str | None = None
    outcome: str | None = None
    plant: str | None = None
    tag: str | None = None
    since: datetime | None = None
    run_ids: Sequence[str] = field(default_factory=tuple)

    def keep(self, entry: Entry) -> bool:
        return (
            (self.variant is None or entry.variant == self.variant)
            and (self.status is None or entry.status == self.status)
            and (self.outcome is None or entry.outcome == self.outcome)
            and (self.plant is None or entry.plant == self.plant)
            and (self.tag is None or self.tag in entry.tags)
            and (self.since is None or _started(entry) >= self.since)
            and (not self.run_ids or any(entry.run_id.startswith(r) for r in self.run_ids))
        )


def _started(entry: Entry) -> datetime:
    return datetime.fromisoformat(entry.started_utc)


def recordings_in(paths: Iterable[Path]) -> list[Path]:
    """The recordings ``paths`` name: folders' ``*.rrd`` and ``*.rrd.partial``, files as
    given; a path that does not exist is one ConfigError."""
    found: list[Path] = []
    for path in paths:
        if path.is_dir():
            found.extend(sorted(path.glob("*.rrd")) + sorted(path.glob("*.rrd" + PARTIAL_SUFFIX)))
        elif path.is_file():
            found.append(path)
        else:
            raise ConfigError(f"{path} does not exist; give a recordings folder or .rrd files")
    return found


def _read_entries(path: Path) -> list[dict[str, Any]]:
    """The entries of one recording, from its properties alone (no rows replayed)."""
    from heli_service.record.readback import read_runs

    runs = read_runs(path, properties_only=True)
    size = path.stat().st_size
    entries = []
    for run in runs:
        result = run.result
        metrics = result.metrics if result is not None else {}
        samples = result.samples if result is not None else 0

        def settled(axis: str, metrics=metrics) -> float | None:
            value = metrics.get(axis, {}).get("max_abs_e_settled")
            return None if value is None or value != value else float(value)

        outcome = result.outcome if result is not None else None
        entries.append(
            {
                "path": str(path),
                "run_id": str(run.properties.get("run_id", "")),
                "label": run.label,
                "started_utc": str(run.properties.get("started_utc", "")),
                "variant": str(run.properties.get("variant", run.config.run.variant)),
                "plant": str(run.properties.get("plant_kind", run.config.plant.kind)),
                "status": "" if result is None or result.status is None else str(result.status),
                "outcome": "" if outcome is None else str(outcome),
                "duration_s": samples / run.config.run.rate_hz,
                "samples": samples,
                "settled_pitch_rad": settled("pitch"),
                "settled_yaw_rad": settled("yaw"),
                "size_bytes": size,
                "in_progress": path.name.endswith(PARTIAL_SUFFIX),
            }
        )
    return entries


def _load_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except FileNotFoundError:
        return {}
    except (OSError, json.JSONDecodeError):
        return {}  # a damaged cache is rebuilt (the notes file is checked by notes())


def _save_json(path: Path, data: dict[str, Any]) -> None:
    """Whole or not at all (another ``heli`` may read it meanwhile)."""
    partial = path.with_name(f".{path.name}.{os.getpid()}.writing")
    partial.write_text(json.dumps(data, indent=1, sort_keys=True))
    partial.replace(path)


def notes(folder: Path) -> dict[str, dict[str, Any]]:
    """The tags and notes of ``folder``'s runs, by run id."""
    path = folder / NOTES_FILE
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise RecordingError(f"{path} cannot be read ({exc}); fix or move it") from None
    return data if isinstance(data, dict) else {}


def entries(paths: Iterable[Path]) -> tuple[list[Entry], list[str]]:
    """The runs of the recordings ``paths`` name, newest first, with their tags and notes; and
    one line per recording that could not be read. Each folder's index is brought up to date."""
    files = recordings_in(paths)
    by_folder: dict[Path, list[Path]] = {}
    for file in files:
        by_folder.setdefault(file.parent, []).append(file)
    found: list[Entry] = []
    unreadable: list[str] = []
    for folder, members in by_folder.items():
        index_path = folder / INDEX_FILE
        index = _load_json(index_path)
        changed = False
        lab = notes(folder)
        for file in members:
            stat = file.stat()
            stamp = [stat.st_size, stat.st_mtime_ns]
            cached = index.get(file.name)
            if cached is None or cached.get("stamp") != stamp:
                try:
                    cached = {"stamp": stamp, "entries": _read_entries(file)}
                except RecordingError as exc:  # said at every listing, read again if it changes
                    cached = {"stamp": stamp, "entries": [], "error": str(exc)}
                index[file.name] = cached
                changed = not file.name.endswith(PARTIAL_SUFFIX) or changed
            if cached.get("error"):
                unreadable.append(cached["error"])
            for data in cached["entries"]:
                own = lab.get(data["run_id"], {})
                found.append(
                    Entry(
                        **{**data, "path": str(file)},
                        tags=tuple(own.get("tags", ())),
                        note=str(own.get("note", "")),
                    )
                )
        stale = [name for name in index if not (folder / name).exists()]
        for name in stale:
            del index[name]
        if changed or stale:
            try:
                _save_json(index_path, index)
            except OSError:
                pass  # a read-only folder still lists, from the files
    found.sort(key=lambda e: (e.started_utc, e.run_id), reverse=True)
    return found, unreadable


def one_run(paths: Iterable[Path], run: str) -> Entry:
    """The run whose id is (or starts with) ``run``: one ConfigError naming none, or several."""
    matches = [e for e in entries(paths)[0] if e.run_id.startswith(run) or e.run_id == run]
    if not matches:
        raise ConfigError(f"no run {run!r} in the recordings (heli ls lists them)")
    ids = sorted({e.run_id for e in matches})
    if len(ids) > 1:
        raise ConfigError(f"{run!r} names {len(ids)} runs ({', '.join(ids[:4])}…); give more")
    return matches[0]


def annotate(entry: Entry, tags: Sequence[str] = (), note: str | None = None) -> None:
    """Add ``tags`` (and set ``note``) to ``entry``'s run, in its folder's notes file."""
    folder = Path(entry.path).parent
    lab = notes(folder)
    own = lab.setdefault(entry.run_id, {})
    if tags:
        own["tags"] = sorted({*own.get("tags", []), *tags})
    if note is not None:
        own["note"] = note
    try:
        _save_json(folder / NOTES_FILE, lab)
    except OSError as exc:
        raise RecordingError(f"cannot write {folder / NOTES_FILE}: {exc.strerror}") from None


def removable(chosen: Sequence[Entry], every: Sequence[Entry]) -> tuple[list[Path], list[str]]:
    """The recordings removing the runs ``chosen`` (of ``every`` run listed) would delete, and
    a line for each one kept: a run in progress (a ``.partial``), or a comparison that also
    holds runs not chosen."""
    by_path: dict[str, list[Entry]] = {}
    for entry in chosen:
        by_path.setdefault(entry.path, []).append(entry)
    remove, kept = [], []
    for path, runs in by_path.items():
        if any(e.in_progress for e in runs):
            kept.append(f"{path}: a run in progress (or one that never closed it); not removed")
        elif len(runs) < sum(1 for e in every if e.path == path):
            kept.append(f"{path}: a comparison that also holds runs not chosen; not removed")
        else:
            remove.append(Path(path))
    return remove, kept
