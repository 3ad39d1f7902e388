"""Read a heli recording back as :class:`RecordedRun` (rerun-sdk 0.41 ``RrdReader``).

The inverse of :mod:`heli_service.record.writer`: the entity contract
(:mod:`heli_service.record.contract`) is mapped back to the signal columns of
:mod:`heli_service.schema`, so metrics, reports and comparisons run on exactly the numbers
the loop produced. :class:`RecordedRun` is also what a comparison holds for a run made now
(:func:`heli_service.record.compare.from_result`): a run in the recording's terms.
"""

from __future__ import annotations

import json
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from heli_service import config as config_mod
from heli_service.config import Config
from heli_service.core.kernels.layout import OWN_SIGNALS
from heli_service.core.metrics import Outcome
from heli_service.core.model import AXES
from heli_service.errors import ConfigError, RecordingError
from heli_service.record.contract import (
    COMPARISON_LABELS,
    COMPARISON_PROPERTIES,
    ENTITIES,
    EVENT_DATA_FIELD,
    EVENT_KIND_FIELD,
    EVENTS_ENTITY,
    HELI_PROPERTIES,
    RESULT_PROPERTIES,
    RUNS_ROOT,
    STEP_TIMELINE,
    TIME_TIMELINE,
    entity_path,
    property_path,
    recorded_labels,
    run_root,
)
from heli_service.record.rrd_file import whole_length
from heli_service.run.result import Event, RunSummary, metrics_of, run_outcome
from heli_service.schema import COLUMN, WIDTH, EventKind, Variant

SCALARS = "Scalars:scalars"
TEXT = "TextLog:text"


@dataclass
class RecordedRun:
    """One run in the recording's terms: read back, or made now and about to be recorded."""

    label: str  #: its label in a comparison, else its variant (``ppc`` / ``no_ppc``)
    samples: np.ndarray  #: (n, WIDTH) rows in the order of ``schema.NAMES``
    events: list[Event]
    properties: dict[str, Any]  #: the ``heli`` recording properties (run id, variant, …)
    result: RunSummary | None  #: how it ended (the ``result`` properties); None if cut short
    config: Config  #: validated from the ``config_json`` property
    path: Path | None = None  #: the recording it was read from (None: made now)
    #: the loop's own metrics for a run made now; None: recomputed from the samples
    loop_metrics: dict[str, dict[str, float]] | None = field(default=None, repr=False)

    @property
    def metrics(self) -> dict[str, dict[str, float]]:
        """Per-axis metrics: the loop's own, or computed from the samples and events."""
        if self.loop_metrics is None:
            self.loop_metrics = metrics_of(self.samples, self.events, self.config)
        return self.loop_metrics

    @property
    def outcome(self) -> Outcome:
        """What the run achieved, from its metrics and its recorded status (none: unfinished)."""
        return run_outcome(self.metrics, None if self.result is None else self.result.status)

    def column(self, name: str) -> np.ndarray:
        """One signal by name (see :mod:`heli_service.schema`)."""
        return self.samples[:, COLUMN[name]]

    @property
    def own_labels(self) -> tuple[tuple[str, str], ...]:
        """A plug-in law's own signals, (name, unit) each, as the recording names them."""
        return recorded_labels(self.properties)

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """Every signal by name, in the schema's order (views of :attr:`samples`; units in
        :attr:`units`); a plug-in law's own signals by the names it gives them, in place of the
        generic ``law_i`` columns (the ones it does not use are left out)."""
        labels = self.own_labels
        named: dict[str, np.ndarray] = {}
        for name, index in COLUMN.items():
            if name in OWN_SIGNALS:
                i = OWN_SIGNALS.index(name)
                if i < len(labels):
                    named[labels[i][0]] = self.samples[:, index]
                continue
            named[name] = self.samples[:, index]
        return named

    @property
    def units(self) -> dict[str, str]:
        """The unit of each of :attr:`signals` (:data:`heli_service.schema.UNITS`; a plug-in's
        own signals, the units it gives them)."""
        from heli_service.schema import UNITS

        return {**UNITS, **dict(self.own_labels)}

    def to_dataframe(self):
        """The signals as a pandas DataFrame, one row per sample, one column per signal; the
        units in ``frame.attrs["units"]`` (pandas is the optional extra ``heli-service[pandas]``)."""
        frame = _pandas().DataFrame(self.signals)
        frame.attrs["units"] = {name: self.units[name] for name in frame.columns}
        frame.attrs["run_id"] = str(self.properties.get("run_id", ""))
        return frame


def _pandas():
    try:
        import pandas
    except ImportError:
        raise ConfigError(
            "to_dataframe needs pandas: pip install 'heli-service[pandas]' (or pandas)"
        ) from None
    return pandas


@dataclass(frozen=True)
class RunTable:
    """Many runs' identity, end and metrics, one row each (:func:`heli_service.load_many`):
    ``path``, ``label``, ``run_id``, ``variant``, ``plant``, ``status``, ``reason``,
    ``outcome``, ``samples``, ``duration_s`` and ``<axis>.<metric>`` (units:
    :data:`~heli_service.core.metrics.METRIC_UNITS`)."""

    rows: list[dict[str, Any]]

    def __len__(self) -> int:
        return len(self.rows)

    def __iter__(self):
        return iter(self.rows)

    def to_dataframe(self):
        """The table as a pandas DataFrame (pandas: the optional extra)."""
        return _pandas().DataFrame(self.rows)


def run_row(run: RecordedRun) -> dict[str, Any]:
    """One run's row of a :class:`RunTable`: its recorded end, its metrics (recorded, else
    computed from the samples)."""
    result = run.result
    metrics = result.metrics if result is not None and result.metrics else run.metrics
    row: dict[str, Any] = {
        "path": str(run.path) if run.path else None,
        "label": run.label,
        "run_id": str(run.properties.get("run_id", "")),
        "variant": str(run.config.run.variant),
        "plant": str(run.properties.get("plant", run.config.plant.kind)),
        "status": None if result is None or result.status is None else str(result.status),
        "reason": None if result is None else (result.reason or None),
        "outcome": str(run.outcome),
        "samples": len(run.samples),
        "duration_s": len(run.samples) / run.config.run.rate_hz,
    }
    for axis, values in metrics.items():
        row.update({f"{axis}.{name}": float(value) for name, value in values.items()})
    return row


def _first(value: Any) -> Any:
    return value[0] if isinstance(value, list) and len(value) == 1 else value


def _open(path: Path, only: str | None = None):
    """Every chunk of the recording ``path`` (``only``: those of entities matching that
    path pattern); a torn last message is cut off, a damaged file one RecordingError."""
    from rerun.chunk import RrdReader

    def chunks(file: str) -> list:
        stream = RrdReader(file).stream()
        return list(stream.filter(content=only) if only else stream)

    if not path.exists():
        raise RecordingError(f"{path} does not exist")
    if not path.is_file():
        raise RecordingError(f"{path} is not a file")
    try:
        with warnings.catch_warnings():  # a .partial file has no footer; it is still readable
            warnings.simplefilter("ignore")
            whole = whole_length(path)
            if 0 < whole < path.stat().st_size:  # a torn last message (killed, disk full)
                with tempfile.TemporaryDirectory() as folder:
                    cut = Path(folder) / path.name
                    with path.open("rb") as src:
                        cut.write_bytes(src.read(whole))
                    return chunks(str(cut))
            return chunks(str(path))
    except Exception as exc:  # the reader signals bad files with several exception types
        raise RecordingError(
            f"{path} cannot be read as a Rerun recording (truncated, damaged or not an .rrd: {exc})"
        ) from None


def read_runs(path: Path | str, properties_only: bool = False) -> list[RecordedRun]:
    """Every run in ``path``: the one run of a plain recording, or each run of a comparison.
    ``properties_only``: their identity, config and recorded end, without their samples and
    events (a catalog's read: the file's properties, not its rows)."""
    path = Path(path)
    chunks = _open(path, "/__properties/**" if properties_only else None)
    head, tail = property_path(RUNS_ROOT, ""), f".{HELI_PROPERTIES}"
    labels = sorted(
        {
            str(c.entity_path)[len(head) : -len(tail)]
            for c in chunks
            if str(c.entity_path).startswith(head) and str(c.entity_path).endswith(tail)
        }
    )
    if not labels:
        return [run_from_chunks(path, chunks)]
    order = _comparison_order(chunks)
    labels.sort(key=lambda label: order.index(label) if label in order else len(order))
    return [run_from_chunks(path, chunks, run_root(label)) for label in labels]


def pick_run(runs: list[RecordedRun], label: str | None, path: Path | str) -> RecordedRun:
    """The run labelled ``label`` among ``runs`` (read from ``path``); with no label, the only
    one (a comparison recording holds several: name one)."""
    labels = [run.label for run in runs]
    if label is None:
        if len(runs) == 1:
            return runs[0]
        raise ConfigError(
            f"{path} is a comparison of {len(runs)} runs ({', '.join(labels)}); name one "
            "(--run LABEL, or load(path, run=LABEL))"
        )
    for run in runs:
        if run.label == label:
            return run
    raise ConfigError(f"{path} holds no run {label!r}; it holds {', '.join(labels)}")


def _comparison_order(chunks: list) -> list[str]:
    for chunk in chunks:
        if str(chunk.entity_path) == property_path("", COMPARISON_PROPERTIES):
            row = chunk.to_record_batch().to_pylist()[0]
            return list(json.loads(_first(row.get(COMPARISON_LABELS, "[]"))))
    return []


def read_run(path: Path | str, prefix: str = "") -> RecordedRun:
    """Read the run recorded in ``path`` (under ``/<prefix>`` for comparison recordings)."""
    path = Path(path)
    chunks = _open(path)
    return run_from_chunks(path, chunks, prefix)


def run_from_chunks(path: Path, chunks: list, prefix: str = "") -> RecordedRun:
    """Assemble one run (the one under ``/<prefix>``) from already loaded chunks."""
    prefix = prefix.strip("/")
    found: dict[str, dict[str, Any]] = {HELI_PROPERTIES: {}, RESULT_PROPERTIES: {}}
    properties = {property_path(prefix, name): name for name in found}
    wanted = {entity_path(prefix, name): name for name in ENTITIES}
    events_path = entity_path(prefix, EVENTS_ENTITY)
    per_entity: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    events: list[Event] = []
    for chunk in chunks:
        entity = str(chunk.entity_path)
        if entity in properties:
            row = chunk.to_record_batch().to_pylist()[0]
            found[properties[entity]].update(
                {k: _first(v) for k, v in row.items() if not k.startswith("rerun.")}
            )
        elif entity in wanted:
            batch = chunk.to_record_batch()
            if {SCALARS, STEP_TIMELINE} <= set(batch.schema.names):
                per_entity.setdefault(wanted[entity], []).append(_scalars(batch))
        elif entity == events_path:
            batch = chunk.to_record_batch()
            if {TIME_TIMELINE, EVENT_KIND_FIELD, TEXT} <= set(batch.schema.names):
                events.extend(_events(batch))
    props = found[HELI_PROPERTIES]
    if not props:
        raise RecordingError(
            f"{path} is not a heli run recording (no heli properties"
            + (f" under /{prefix}" if prefix else "")
            + ")"
        )
    events.sort(key=lambda event: (event.step, event.time_s))
    return RecordedRun(
        label=prefix.rsplit("/", 1)[-1] if prefix else str(props.get("variant", path.stem)),
        samples=_assemble(per_entity) if per_entity else np.empty((0, WIDTH)),
        events=events,
        properties=props,
        result=_result(path, found[RESULT_PROPERTIES], str(props.get("run_id", ""))),
        config=_config(path, props),
        path=path,
    )


def _result(path: Path, props: dict[str, Any], run_id: str) -> RunSummary | None:
    """How the run ended, from its ``result`` properties (None: they are not there)."""
    try:
        return RunSummary.from_properties(props, run_id)
    except (ValueError, TypeError) as exc:
        raise RecordingError(f"{path}: its end-of-run record cannot be read ({exc})") from None


def _config(path: Path, props: dict[str, Any]) -> Config:
    """The run's config, validated from its ``config_json`` property."""
    try:
        data = upgraded_config(json.loads(props["config_json"]))
        return config_mod.validate(data, source="config_json")
    except (KeyError, json.JSONDecodeError, ConfigError) as exc:
        raise RecordingError(f"{path} holds no valid run config ({exc})") from None


def upgraded_config(data: Any) -> Any:
    """A recorded config in today's keys: ``run.global_ppc`` true/false (recordings made before
    the three variants) is ``run.variant`` ppc/no_ppc."""
    run = data.get("run") if isinstance(data, dict) else None
    if not isinstance(run, dict) or "global_ppc" not in run:
        return data
    run = dict(run)
    global_ppc = run.pop("global_ppc")
    run.setdefault("variant", str(Variant.PPC if global_ppc else Variant.NO_PPC))
    return {**data, "run": run}


def _scalars(batch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps, times [s] and the (n, k) values of one chunk of a scalar entity."""
    step = batch.column(STEP_TIMELINE).to_numpy()
    time_s = batch.column(TIME_TIMELINE).cast("int64").to_numpy() * 1e-9
    values = batch.column(SCALARS).flatten().to_numpy(zero_copy_only=False)
    return step, time_s, values.reshape(len(step), -1)


def _events(batch) -> list[Event]:
    """The events of one chunk of ``/events`` (text, kind and data as the writer logged them)."""
    times = batch.column(TIME_TIMELINE).cast("int64").to_numpy() * 1e-9
    names = (STEP_TIMELINE, EVENT_KIND_FIELD, TEXT, EVENT_DATA_FIELD)
    columns = (batch.column(name).to_pylist() for name in names)
    return [
        Event(
            int(step),
            float(time_s),
            EventKind(_first(kind)),
            _first(text),
            json.loads(_first(data)),
        )
        for time_s, step, kind, text, data in zip(times.tolist(), *columns, strict=True)
    ]


def _assemble(per_entity: dict) -> np.ndarray:
    """The row table from each entity's chunks, on the steps of the contract's first entity."""
    first = next(iter(ENTITIES))
    if first not in per_entity:
        return np.empty((0, WIDTH))
    steps = np.unique(np.concatenate([s for s, _, _ in per_entity[first]]))
    rows = np.full((len(steps), WIDTH), np.nan)
    rows[:, COLUMN["step"]] = steps
    for name, parts in per_entity.items():
        step = np.concatenate([s for s, _, _ in parts])
        time_s = np.concatenate([t for _, t, _ in parts])
        values = np.concatenate([v for _, _, v in parts])
        index = np.searchsorted(steps, step)
        ok = (index < len(steps)) & (steps[np.minimum(index, len(steps) - 1)] == step)
        index, values, time_s = index[ok], values[ok], time_s[ok]
        rows[index, COLUMN["time_s"]] = time_s
        columns = ENTITIES[name].columns
        # a funnel entity's series are e, +I, −I; a law without a funnel records e alone
        for j, column in enumerate(columns[: values.shape[1]]):
            rows[index, COLUMN[column]] = values[:, j]
    _infinite_bounds(rows)
    complete = ~np.isnan(rows[:, COLUMN["time_s"]])
    return rows[complete]


def _infinite_bounds(rows: np.ndarray) -> None:
    """Turn the NaN gaps of the bounds back into ∞ where they are a funnel start (in place).

    The writer logs ∞ as a NaN gap; ω beside it tells the two apart: ω = 1 is a funnel start
    (I = ∞), a NaN bound with ω < 1 or without ω stays missing. A recording from before ω was
    recorded (no ω anywhere) reads every NaN bound as ∞, as it was written.
    """
    for axis in AXES:
        bound = rows[:, COLUMN[f"bound_{axis}"]]
        omega = rows[:, COLUMN[f"omega_{axis}"]]
        if np.all(np.isnan(bound)) and np.all(np.isnan(omega)):
            continue  # no funnel recorded (a law without one): nothing to read as ∞
        gap = np.isnan(bound)
        if not np.all(np.isnan(omega)):
            gap &= omega >= 1.0
        bound[gap] = np.inf
