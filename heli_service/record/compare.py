"""Comparing runs: the variants (global PPC, its ablation, conventional PPC) re-run on identical
conditions, or runs read back.

A comparison is a list of :class:`~heli_service.record.readback.RecordedRun` (label, samples,
events, recording properties, typed config, metrics), made either from fresh
:class:`~heli_service.run.result.RunResult` s (:func:`from_result`) or read from recordings
(:func:`load_recordings`). From it come one comparison recording (each run under
``/runs/<label>/`` with the contract's sub-paths, :class:`ComparisonWriter`), the metrics side
by side with their ratios, and a figure in the manner of the seed's Figures 3/4. The Rerun
viewer cannot overlay two files, hence one recording with re-prefixed paths.
"""

from __future__ import annotations

import json
import re
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from heli_service.config import Config
from heli_service.core.metrics import METRIC_NAMES
from heli_service.core.model import AXES
from heli_service.errors import ConfigError, RecordingError
from heli_service.record.contract import (
    COMPARISON_LABELS,
    COMPARISON_PROPERTIES,
    HELI_PROPERTIES,
    PARTIAL_SUFFIX,
    RESULT_PROPERTIES,
    run_root,
)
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
from heli_service.run.result import RunResult, json_safe
from heli_service.run.schema import Variant

LABEL_PATTERN = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_-]*$")


def from_result(result: RunResult, label: str | None = None) -> RecordedRun:
    """A run made now, in the terms it will be recorded in (its metrics are the loop's own)."""
    return RecordedRun(
        label=label or str(result.info.variant),
        samples=result.samples,
        events=list(result.events),
        properties=run_properties(result.info),
        result=result_properties(result),
        config=result.info.config,
        loop_metrics=result.metrics,
    )


def load_recordings(
    paths: Sequence[Path],
    labels: Sequence[str] | None = None,
    *,
    partial: bool = False,
    empty: bool = False,
) -> list[RecordedRun]:
    """Read runs from recordings, refusing incomplete files and files that are not heli runs.

    ``labels`` renames the runs in order (default: their own labels, made unique).
    ``partial`` also takes a recording that was never closed (a ``.partial``, or one without
    its end-of-run record): what it holds, with an empty ``result``. ``empty`` also takes a
    closed run without samples (one that failed at its first sample: a report, not a plot).
    """
    runs = [run for path in paths for run in _read_complete(Path(path), partial, empty)]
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
    return [replace(run, label=name) for run, name in zip(runs, names, strict=True)]


def _read_complete(path: Path, partial: bool = False, empty: bool = False) -> list[RecordedRun]:
    """The runs of one recording that was closed whole, each with an outcome and samples
    (with ``partial``, also one that was not: its runs then have no outcome)."""
    hint = f"`heli report --partial {path}` reads what it holds"
    if path.name.endswith(PARTIAL_SUFFIX) and not partial:
        raise RecordingError(
            f"{path} is an unfinished recording (the run did not close it); {hint}"
        )
    runs = read_runs(path)
    for run in runs:
        if not run.result and not partial:
            raise RecordingError(
                f"{path} is incomplete (no end-of-run record: the run did not close it, or it "
                f"is still being written); {hint}"
            )
        if len(run.samples) == 0 and not (empty and run.result):
            raise RecordingError(f"{path} holds no samples")
    return runs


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


def figure_title(runs: Sequence[RecordedRun]) -> str:
    """``ppc vs no_ppc — x0 = (…), 20 s at 1000 Hz`` (the conditions of the first run)."""
    first = runs[0].config.run
    labels = " vs ".join(run.label for run in runs)
    return f"{labels} — x0 = {list(first.x0)}, {first.duration_s:g} s at {first.rate_hz:g} Hz"


class ComparisonWriter:
    """One recording with every run under ``/runs/<label>/`` and the overlay dashboard.

    Made before the runs are (the target is checked then, so a bad path fails before any
    work); :meth:`write` writes ``<path>.partial`` and renames it once it is whole.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        check_writable(self.path)

    def write(self, runs: Sequence[RecordedRun]) -> Path:
        """Write ``runs`` (in order: the first one's colours are the contract's defaults)."""
        from dashboards import comparison

        partial = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        labels = [run.label for run in runs]
        rec = open_stream(f"compare-{self.path.stem}", partial, comparison(labels))
        try:
            rec.send_recording_name(f"compare: {' vs '.join(labels)}")
            send_properties(rec, COMPARISON_PROPERTIES, {COMPARISON_LABELS: json.dumps(labels)})
            for index, run in enumerate(runs):
                _send_run(rec, run, index)
        finally:
            close_stream(rec)
        partial.replace(self.path)
        return self.path


def _send_run(rec, run: RecordedRun, index: int) -> None:
    root = run_root(run.label)
    send_properties(rec, HELI_PROPERTIES, run.properties, root)
    if run.result:
        send_properties(rec, RESULT_PROPERTIES, run.result, root)
    send_styles(rec, root, run.label, index)
    send_rows(rec, run.samples, root)
    for event in run.events:
        send_event(rec, event, root)


def metrics_document(
    runs: Sequence[RecordedRun], infeasible: Mapping[str, str] | None = None
) -> dict[str, Any]:
    """``{"runs": {label: {"pitch": {...}, "yaw": {...}}}, "ratios": ...}`` (ratios to the first);
    ``infeasible`` (label → reason: variants that could not start) adds ``"infeasible"``."""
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
    document = {
        "runs": {run.label: run.metrics for run in runs},
        "ratios_to": first.label,
        "ratios": ratios,
    }
    if infeasible:
        document["infeasible"] = dict(infeasible)
    return json_safe(document)


def ratio(value: float, reference: float) -> float:
    """value / reference, with 0/0 = 1 and x/0 = inf."""
    if reference == 0:
        return 1.0 if value == 0 else float("inf")
    return value / reference


def same_conditions(cfg: Config, variants: Sequence[Variant] = tuple(Variant)) -> list[Config]:
    """``cfg`` once per variant (default all three): identical but for ``run.variant``."""
    return [
        cfg.model_copy(update={"run": cfg.run.model_copy(update={"variant": variant})})
        for variant in variants
    ]
