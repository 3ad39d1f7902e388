"""Comparing runs: with vs without global PPC, re-run on identical conditions or read back.

A comparison is a list of :class:`RunView` (label + sample table + events + provenance), made
either from fresh :class:`~heli_service.run.loop.RunResult` s or from recordings. From it come one
comparison recording (each run under ``/runs/<label>/`` with the contract's sub-paths), the
metrics side by side with their ratios, and a figure in the manner of the seed's Figures 3/4.
The Rerun viewer cannot overlay two files, hence one recording with re-prefixed paths.
"""

from __future__ import annotations

import json
import re
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from heli_service.config import Config
from heli_service.core.metrics import METRIC_NAMES
from heli_service.core.model import AXES
from heli_service.errors import ConfigError, RecordingError
from heli_service.record.contract import PARTIAL_SUFFIX, RUNS_ROOT
from heli_service.record.readback import RecordedRun, read_runs
from heli_service.record.writer import (
    check_writable,
    close_stream,
    open_stream,
    result_properties,
    run_properties,
    send_event,
    send_properties,
    send_rows,
    send_styles,
)
from heli_service.run.result import Event, RunResult, json_safe, metrics_of
from heli_service.run.schema import COLUMN

LABEL_PATTERN = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_-]*$")


@dataclass
class RunView:
    """One run as a comparison sees it."""

    label: str
    samples: np.ndarray  #: (n, WIDTH) rows, see :mod:`heli_service.run.schema`
    events: list[Event]
    properties: dict[str, Any]  #: the ``heli`` recording properties
    result: dict[str, Any] = field(default_factory=dict)  #: the ``result`` properties
    metrics: dict[str, dict[str, float]] = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        return self.samples[:, COLUMN[name]]

    @property
    def settle_s(self) -> float:
        return float(json.loads(self.properties["config_json"])["run"]["settle_s"])


def from_result(result: RunResult, label: str | None = None) -> RunView:
    """A fresh run (its metrics are the loop's own)."""

    return RunView(
        label or result.info.variant,
        result.samples,
        list(result.events),
        run_properties(result.info),
        result_properties(result),
        result.metrics,
    )


def from_recording(run: RecordedRun, label: str | None = None) -> RunView:
    """A run read back; its metrics are recomputed from the recorded samples."""
    view = RunView(label or run.label, run.samples, run.events, run.properties, run.result)
    view.metrics = metrics_of(view.samples, view.events, view.settle_s)
    return view


def load_recordings(paths: Sequence[Path], labels: Sequence[str] | None = None) -> list[RunView]:
    """Read runs from recordings, refusing incomplete files and files that are not heli runs."""
    runs: list[RecordedRun] = []
    for path in paths:
        path = Path(path)
        if path.name.endswith(PARTIAL_SUFFIX):
            raise RecordingError(
                f"{path} is an unfinished recording (the run did not close it); "
                "rename it without .partial to use what it holds"
            )
        found = read_runs(path)
        for run in found:
            if not run.result:
                raise RecordingError(
                    f"{path} is incomplete (no end-of-run record: truncated, or still being written)"
                )
            if len(run.samples) == 0:
                raise RecordingError(f"{path} holds no samples")
        runs.extend(found)
    if labels is not None:
        if len(labels) != len(runs):
            raise ConfigError(
                f"--labels names {len(labels)} runs but the recordings hold {len(runs)}"
            )
        names = list(labels)
    else:
        names = unique_labels([run.label for run in runs])
    for name in names:
        check_label(name)
    if len(set(names)) != len(names):
        raise ConfigError(f"labels must be unique, got {', '.join(names)}")
    return [from_recording(run, name) for run, name in zip(runs, names, strict=True)]


def check_label(label: str) -> None:
    """Refuse a label that cannot be an entity-path part."""
    if not LABEL_PATTERN.match(label):
        raise ConfigError(
            f"label {label!r} must be letters, digits, '_' or '-' (it becomes an entity path)"
        )


def unique_labels(labels: Sequence[str]) -> list[str]:
    """``ppc, ppc`` → ``ppc, ppc_2``."""
    seen: dict[str, int] = {}
    out = []
    for label in labels:
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f"{label}_{seen[label]}")
    return out


def comparison_path(folder: Path) -> Path:
    """A time-sortable file name for a comparison recording under ``folder``."""
    now = datetime.now(UTC)
    return folder / f"{now:%Y%m%dT%H%M%SZ}-compare-{uuid.uuid4().hex[:6]}.rrd"


def write_comparison(path: Path, runs: Sequence[RunView]) -> Path:
    """One recording with every run under ``/runs/<label>/`` and the overlay dashboard."""
    from dashboards import comparison

    check_writable(path)
    partial = path.with_name(path.name + PARTIAL_SUFFIX)
    labels = [run.label for run in runs]
    rec = open_stream(f"compare-{path.stem}", partial, comparison(labels))
    try:
        rec.send_recording_name(f"compare: {' vs '.join(labels)}")
        send_properties(rec, "comparison", {"labels": json.dumps(labels)})
        for index, run in enumerate(runs):
            root = f"{RUNS_ROOT}/{run.label}"
            send_properties(rec, "heli", run.properties, root)
            if run.result:
                send_properties(rec, "result", run.result, root)
            send_styles(rec, root, run.label, index)
            send_rows(rec, run.samples, root)
            for event in run.events:
                send_event(rec, event, root)
    finally:
        close_stream(rec)
    partial.replace(path)
    return path


def metrics_document(runs: Sequence[RunView]) -> dict[str, Any]:
    """``{"runs": {label: {"pitch": {...}, "yaw": {...}}}, "ratios": ...}`` (ratios to the first)."""
    first = runs[0]
    ratios = {
        run.label: {
            axis: {
                name: ratio(run.metrics[axis][name], first.metrics[axis][name])
                for name in METRIC_NAMES
            }
            for axis in AXES
        }
        for run in runs[1:]
    }
    return json_safe(
        {
            "runs": {run.label: run.metrics for run in runs},
            "ratios_to": first.label,
            "ratios": ratios,
        }
    )


def ratio(value: float, reference: float) -> float:
    """value / reference, with 0/0 = 1 and x/0 = inf."""
    if reference == 0:
        return 1.0 if value == 0 else float("inf")
    return value / reference


def same_conditions(cfg: Config) -> list[Config]:
    """The two variants of ``cfg``: identical but for ``run.global_ppc``."""
    return [
        cfg.model_copy(update={"run": cfg.run.model_copy(update={"global_ppc": g})})
        for g in (True, False)
    ]
