"""Comparing runs: the variants (global PPC, its ablation, conventional PPC) re-run on identical
conditions, or runs read back.

A comparison is a list of :class:`~heli_service.record.readback.RecordedRun` (label, samples,
events, recording properties, typed config, metrics), made either from fresh
:class:`~heli_service.run.result.RunResult` s (:func:`from_result`) or read from recordings
(:func:`load_recordings`). What is compared is checked first (:func:`check_comparable`: two
runs at least, none twice; :func:`condition_differences`: the conditions that should agree).
From it come one comparison recording (each run under ``/runs/<label>/`` with the contract's
sub-paths, :class:`ComparisonWriter`), the metrics side by side (:func:`metrics_document`:
ratios to the first run for continuous metrics, differences for counts, the config keys that
differ) and a figure in the manner of the seed's Figures 3/4. The Rerun viewer cannot overlay
two files, hence one recording with re-prefixed paths.
"""

from __future__ import annotations

import json
import math
import re
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from datetime import UTC, datetime
from numbers import Integral, Real
from pathlib import Path
from typing import Any, TypeGuard

from heli_service.config import Config, dotted_keys
from heli_service.core.metrics import METRIC_UNITS, Outcome
from heli_service.core.model import AXES
from heli_service.errors import ConfigError, RecordingError
from heli_service.record.contract import (
    COMPARISON_LABELS,
    COMPARISON_PROPERTIES,
    HELI_PROPERTIES,
    PARTIAL_SUFFIX,
    RESULT_PROPERTIES,
    recorded_entities,
    run_root,
)
from heli_service.record.readback import RecordedRun, read_runs
from heli_service.record.rrd_file import check_writable
from heli_service.record.stream import (
    close_stream,
    open_stream,
    run_properties,
    send_event,
    send_properties,
    send_rows,
    send_styles,
)
from heli_service.run.result import RunResult, json_safe
from heli_service.schema import Variant

LABEL_PATTERN = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_-]*$")


def from_result(result: RunResult, label: str | None = None) -> RecordedRun:
    """A run made now, in the terms it will be recorded in (its metrics are the loop's own)."""
    return RecordedRun(
        label=label or str(result.info.variant),
        samples=result.samples,
        events=list(result.events),
        properties=run_properties(result.info),
        result=result.summary(),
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

    ``labels`` renames the runs in order (default: their variants, a clash told apart by the
    tail of each run id: ``ppc``, ``ppc-7e1d88``). ``partial`` also takes a recording that was
    never closed (a ``.partial``, or one without its end-of-run record): what it holds, with
    an empty ``result``. ``empty`` also takes a closed run without samples (one that failed at
    its first sample: a report, not a plot). A file named twice (the same resolved path) is
    refused: it would be compared with itself.
    """
    seen: dict[Path, Path] = {}
    for path in map(Path, paths):
        resolved = path.resolve()
        if resolved in seen:
            raise ConfigError(
                f"{path} is given twice ({seen[resolved]} is {resolved} too): a run compared "
                "with itself shows nothing"
            )
        seen[resolved] = path
    runs = [run for path in paths for run in _read_complete(Path(path), partial, empty)]
    if labels is not None:
        if len(labels) != len(runs):
            raise ConfigError(
                f"--labels names {len(labels)} runs but the recordings hold {len(runs)}"
            )
        names = list(labels)
    else:
        names = default_labels(runs)
    for name in names:
        check_label(name)
    if len(set(names)) != len(names):
        raise ConfigError(f"labels must be unique, got {', '.join(names)}")
    return [replace(run, label=name) for run, name in zip(runs, names, strict=True)]


def check_comparable(runs: Sequence[RecordedRun]) -> None:
    """Refuse a comparison of fewer than two runs, or one holding the same run twice.

    The same run is the same ``run_id`` (a recording and a comparison recording made from it
    hold the same run under two file names).
    """
    if len(runs) < 2:
        where = f" ({runs[0].path})" if runs and runs[0].path else ""
        raise ConfigError(
            f"a comparison needs two runs at least, got {len(runs)}{where}; "
            "give two recordings, or none to run the variants now"
        )
    first: dict[str, RecordedRun] = {}
    for run in runs:
        run_id = run.properties.get("run_id")
        if run_id is None:
            continue
        if run_id in first:
            other = first[run_id]
            raise ConfigError(
                f"run {run_id} is given twice ({_origin(other)} and {_origin(run)}): "
                "a run compared with itself shows nothing"
            )
        first[run_id] = run


def _origin(run: RecordedRun) -> str:
    return f"{run.path}: {run.label}" if run.path else run.label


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
        if run.result is None and not partial:
            raise RecordingError(
                f"{path} is incomplete (no end-of-run record: the run did not close it, or it "
                f"is still being written); {hint}"
            )
        if len(run.samples) == 0 and not (empty and run.result is not None):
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


def default_labels(runs: Sequence[RecordedRun]) -> list[str]:
    """Each run's own label (its variant); runs sharing one are told apart by their run ids'
    last part (``ppc``, ``ppc-7e1d88``), made unique whatever is left."""
    own = [run.label for run in runs]
    labels = []
    for run, label in zip(runs, own, strict=True):
        tail = str(run.properties.get("run_id", "")).rsplit("-", 1)[-1]
        clash = own.count(label) > 1
        labels.append(f"{label}-{tail}" if clash and LABEL_PATTERN.match(tail) else label)
    return unique_labels(labels)


def comparison_path(folder: Path) -> Path:
    """A time-sortable file name for a comparison recording under ``folder``."""
    now = datetime.now(UTC)
    return folder / f"{now:%Y%m%dT%H%M%SZ}-compare-{uuid.uuid4().hex[:6]}.rrd"


def figure_title(runs: Sequence[RecordedRun]) -> str:
    """``ppc vs no_ppc — x0 = […], 20 s at 1000 Hz; sine reference; plant = model``: each
    condition stated when the runs agree on it, else said to differ (never the first run's
    taken for all). The plant is said against the controller's model: each parameter of the
    simulated plant (``plant.params`` × ``plant.scale``) off ``controller.model``, in %, and
    every ``plant.realism`` key off its default; a rig is named as such."""
    labels = " vs ".join(run.label for run in runs)

    def agreed(values: list, said) -> str | None:
        return said(values[0]) if all(v == values[0] for v in values) else None

    x0 = agreed([list(run.config.run.x0) for run in runs], lambda v: f"x0 = {v}")
    duration = agreed([run.config.run.duration_s for run in runs], lambda v: f"{v:g} s")
    rate = agreed([run.config.run.rate_hz for run in runs], lambda v: f"{v:g} Hz")
    timing = (
        f"{duration} at {rate}"
        if duration and rate
        else ", ".join(
            [duration or "durations differ", rate or "rates differ"]
            if duration or rate
            else ["durations and rates differ"]
        )
    )
    reference = agreed([run.config.reference.kind for run in runs], lambda v: f"{v} reference")
    plant = agreed([plant_said(run.config) for run in runs], str)
    return (
        f"{labels} — {x0 or 'x0 differs'}, {timing}; {reference or 'references differ'}; "
        f"{plant or 'plants differ'}"
    )


def plant_said(cfg: Config) -> str:
    """``plant = model``, ``plant vs model: m +15 %, Kpp -15 %; realism: quantize`` or
    ``plant: the rig (serial)``: how the plant differs from what the controller assumes."""
    if cfg.plant.kind.hardware:
        return f"plant: the rig ({cfg.plant.kind})"
    true = cfg.plant.true_params()
    off = []
    for name, assumed in cfg.controller.model.model_dump().items():
        actual = getattr(true, name)
        if math.isclose(actual, assumed, rel_tol=1e-9, abs_tol=1e-15):
            continue
        off.append(
            f"{name} {100.0 * (actual / assumed - 1.0):+.3g} %"
            if assumed
            else f"{name} {assumed:g} → {actual:g}"
        )
    default = type(cfg.plant.realism)()
    realism = [
        key if value is True else f"{key} = {_said(value)}"
        for key, value in cfg.plant.realism.model_dump(mode="json").items()
        if value != default.model_dump(mode="json")[key]
    ]
    said = f"plant vs model: {', '.join(off)}" if off else "plant = model"
    return f"{said}; realism: {', '.join(realism)}" if realism else said


#: The conditions a comparison is meant to hold equal (config keys or sections, dotted): runs
#: differing in any are compared only after a warning. The variant is what is compared.
CONDITIONS = ("run.duration_s", "run.rate_hz", "reference", "run.x0", "run.seed", "plant")


def flat_config(cfg: Config) -> dict[str, Any]:
    """The config as ``{"run.rate_hz": 1000.0, "run.x0": [...], …}`` (lists stay values)."""
    return dotted_keys(cfg.model_dump(mode="json"))


def config_diff(runs: Sequence[RecordedRun]) -> dict[str, dict[str, Any]]:
    """Every config key whose value is not the same in all runs: ``{key: {label: value}}``
    (a key one run lacks, e.g. from an older version, has ``None`` there)."""
    flats = [flat_config(run.config) for run in runs]
    keys = list(dict.fromkeys(key for flat in flats for key in flat))
    return {
        key: {run.label: flat.get(key) for run, flat in zip(runs, flats, strict=True)}
        for key in keys
        if any(flat.get(key) != flats[0].get(key) for flat in flats[1:])
        or any(key not in flat for flat in flats)
    }


def condition_differences(diff: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The keys of a :func:`config_diff` that are :data:`CONDITIONS`."""
    return [
        key for key in diff if any(key == name or key.startswith(f"{name}.") for name in CONDITIONS)
    ]


#: beyond this many runs a comparison's words name what differs, not every run's value
MANY_RUNS = 4


def differences_warning(diff: Mapping[str, Mapping[str, Any]]) -> str | None:
    """One line naming each differing condition with every run's value (beyond
    :data:`MANY_RUNS` runs: the keys alone), or None."""
    keys = condition_differences(diff)
    if not keys:
        return None
    runs = max((len(diff[key]) for key in keys), default=0)
    if runs > MANY_RUNS:
        shown = ", ".join(keys[:8]) + (f" and {len(keys) - 8} more" if len(keys) > 8 else "")
        return (
            f"the {runs} runs were not made under the same conditions: they differ in {shown}"
            " (--json gives each run's config); compared anyway"
        )
    said = "; ".join(
        f"{key} ({', '.join(f'{label}: {_said(value)}' for label, value in diff[key].items())})"
        for key in keys
    )
    return f"the runs were not made under the same conditions: {said}; compared anyway"


def _said(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else json.dumps(value)


class ComparisonWriter:
    """One recording with every run under ``/runs/<label>/`` and the overlay dashboard.

    Made before the runs are (the target is checked then, so a bad path fails before any
    work); :meth:`write` writes ``<path>.partial`` and renames it once it is whole.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        check_writable(self.path)

    def write(
        self, runs: Sequence[RecordedRun], extra: Callable[[Any], None] | None = None
    ) -> Path:
        """Write ``runs`` (in order: the first one's colours are the contract's defaults);
        ``extra(stream)`` logs anything else the recording holds (a sweep's map)."""
        from dashboards import comparison
        from heli_service.record.figure import largest_limit_v, legend_corners, panel_ranges

        partial = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        labels = [run.label for run in runs]
        dashboard = comparison(
            labels,
            panel_ranges(runs),
            legend_corners(runs),
            largest_limit_v(runs),
            {run.label: recorded_entities(run.properties) for run in runs},
        )
        rec = open_stream(f"compare-{self.path.stem}", partial, dashboard)
        try:
            rec.send_recording_name(f"compare: {' vs '.join(labels)}")
            send_properties(rec, COMPARISON_PROPERTIES, {COMPARISON_LABELS: json.dumps(labels)})
            for index, run in enumerate(runs):
                _send_run(rec, run, index)
            if extra is not None:
                extra(rec)
        finally:
            close_stream(rec)
        partial.replace(self.path)
        return self.path


def _send_run(rec, run: RecordedRun, index: int) -> None:
    root = run_root(run.label)
    send_properties(rec, HELI_PROPERTIES, run.properties, root)
    if run.result is not None:
        send_properties(rec, RESULT_PROPERTIES, run.result.to_properties(), root)
    entities = recorded_entities(run.properties)
    send_styles(rec, root, run.label, index, entities)
    send_rows(rec, run.samples, root, entities)
    for event in run.events:
        send_event(rec, event, root)


def metrics_document(
    runs: Sequence[RecordedRun], infeasible: Mapping[str, str] | None = None
) -> dict[str, Any]:
    """The comparison in numbers (JSON-safe: ∞ and NaN become null).

    ``runs``: each run's metrics (``{label: {"pitch": {...}, "yaw": {...}, …}}``, passed
    through whole); ``outcome``: each run's (DESIGN §9); ``units``: each metric's unit;
    ``ratios``: each later run's continuous metrics over the first run's
    (``ratios_to``), null where that is not a number (a zero or missing denominator);
    ``differences``: its counts (integer metrics, and ``deadline_misses``) minus the first
    run's; ``deadline_misses``: each run's (null: not recorded); ``config_diff``:
    :func:`config_diff`; ``conditions_differ``: the keys of it that
    are :data:`CONDITIONS`; ``infeasible`` (only when given): label → reason of the variants
    that could not start (not among ``runs``).
    """
    first = runs[0]
    ratios: dict[str, dict[str, dict[str, float | None]]] = {}
    differences: dict[str, dict[str, Any]] = {}
    for run in runs[1:]:
        ratios[run.label] = {}
        differences[run.label] = {}
        for axis in AXES:
            mine, theirs = run.metrics.get(axis, {}), first.metrics.get(axis, {})
            ratios[run.label][axis] = {}
            differences[run.label][axis] = {}
            for name in dict.fromkeys([*theirs, *mine]):
                a, b = theirs.get(name), mine.get(name)
                if is_count(a) and is_count(b):
                    differences[run.label][axis][name] = int(b) - int(a)
                elif _is_number(a) or _is_number(b):
                    ratios[run.label][axis][name] = ratio(b, a)
        a, b = _misses(first), _misses(run)
        differences[run.label]["deadline_misses"] = (
            int(b) - int(a) if is_count(a) and is_count(b) else None
        )
    diff = config_diff(runs)
    extra = {"infeasible": dict(infeasible)} if infeasible else {}
    return json_safe(
        {
            **extra,
            "runs": {run.label: run.metrics for run in runs},
            "outcome": {run.label: str(run.outcome) for run in runs}
            | {label: str(Outcome.INFEASIBLE) for label in infeasible or {}},
            "units": METRIC_UNITS,
            "ratios_to": first.label,
            "ratios": ratios,
            "differences": differences,
            "deadline_misses": {run.label: _misses(run) for run in runs},
            "config_diff": diff,
            "conditions_differ": condition_differences(diff),
        }
    )


def _misses(run: RecordedRun) -> int | None:
    """The run's deadline misses (None: its end is not in the recording)."""
    return None if run.result is None else run.result.deadline_misses


def run_info(run: RecordedRun) -> dict[str, Any]:
    """What a report says of a run beside its metrics: identity, how it ended, the conditions
    (seed, x0, rate_hz, duration_s) and the full config as JSON data; the metrics' own
    ``outcome`` when they carry one."""
    cfg = run.config.run
    info = {
        "run_id": run.properties.get("run_id"),
        "variant": run.properties.get("variant"),
        "plant_kind": run.properties.get("plant_kind"),
        "recording": str(run.path) if run.path else None,
        # None: the run did not end in this recording
        "status": None
        if run.result is None or run.result.status is None
        else str(run.result.status),
        "reason": None if run.result is None else run.result.reason,
        "samples": len(run.samples),
        "deadline_misses": _misses(run),
        "seed": cfg.seed,
        "x0": list(cfg.x0),
        "rate_hz": cfg.rate_hz,
        "duration_s": cfg.duration_s,
        "config": run.config.model_dump(mode="json"),
    }
    if "outcome" in run.metrics:
        info["outcome"] = run.metrics["outcome"]
    return json_safe(info)


def is_count(value: Any) -> TypeGuard[Integral]:
    """An integer (a count: violations, funnel events, deadline misses), not a bool."""
    return isinstance(value, Integral) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def ratio(value: Any, reference: Any) -> float | None:
    """value / reference, or None where that is no number: a zero, missing or non-finite
    denominator, or a missing numerator (never 1 or 0 by accident)."""
    if not (_is_number(value) and _is_number(reference)):
        return None
    if reference == 0 or not math.isfinite(float(reference)):
        return None
    quotient = float(value) / float(reference)
    return None if math.isnan(quotient) else quotient


def same_conditions(
    cfg: Config, variants: Sequence[Variant | str] = tuple(Variant)
) -> list[Config]:
    """``cfg`` once per variant (default the seed's three): identical but for ``run.variant``."""
    return [
        cfg.model_copy(update={"run": cfg.run.model_copy(update={"variant": variant})})
        for variant in variants
    ]
