"""Recordings: written through the real Rerun SDK, verified by its CLI, read back in Python."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun.blueprint as rrb
from conftest import blueprint_views
from rerun.chunk import RrdReader

from dashboards import single_run
from heli_service import __version__, config
from heli_service.errors import RecordingError
from heli_service.record.contract import ENTITIES
from heli_service.record.readback import read_run
from heli_service.record.writer import Recorder
from heli_service.run.loop import run_experiment
from heli_service.run.schema import COLUMN, EventKind

CONTRACT = [
    "/tracking/pitch",
    "/tracking/yaw",
    "/error/pitch",
    "/error/yaw",
    "/control/v",
    "/control/u",
    "/nn/weight_norm",
    "/adaptive/xi_hat",
    "/ppc/psi",
    "/timing",
    "/events",
]
RERUN = str(Path(sys.executable).with_name("rerun"))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    cfg = config.load(overrides={"run.duration_s": 3.0, "recording.block_samples": 250})
    result = run_experiment(cfg, taps=[Recorder(path, background=True)])
    return path, result


def test_rerun_verifies_the_file(recorded):
    path, result = recorded
    assert result.recording_path == str(path)
    assert not path.with_name(path.name + ".partial").exists()
    done = subprocess.run(
        [RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr


def test_every_contract_entity_is_there_with_both_timelines(recorded):
    path, _ = recorded
    seen: dict[str, set[str]] = {}
    names: dict[str, list[str]] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        entity = str(chunk.entity_path)
        seen.setdefault(entity, set()).update(batch.schema.names)
        if "SeriesLines:names" in batch.schema.names:
            names[entity] = batch.column("SeriesLines:names").to_pylist()[0]
    for entity in CONTRACT:
        assert entity in seen, f"{entity} missing"
        assert {"time", "step"} <= seen[entity], f"{entity} lacks a timeline"
    assert names["/error/pitch"] == ["e_θ", "+I", "−I"]
    assert names["/tracking/yaw"] == ["φ", "φ_d"]
    assert all("Scalars:scalars" in seen[e] for e in CONTRACT if e != "/events")
    assert "TextLog:text" in seen["/events"]


def test_properties_hold_config_seed_version_and_plant(recorded):
    path, result = recorded
    run = read_run(path)
    assert run.properties["run_id"] == result.info.run_id
    assert run.properties["variant"] == "ppc"
    assert run.properties["plant_kind"] == "sim"
    assert run.properties["version"] == __version__
    assert run.properties["seed"] == 0
    assert run.config == result.info.config
    assert run.result["status"] == "completed"
    assert json.loads(run.result["metrics_json"])["pitch"]["violations"] == 0


def test_samples_read_back_equal_what_the_loop_produced(recorded):
    path, result = recorded
    run = read_run(path)
    assert run.samples.shape == result.samples.shape
    exact = [i for i in range(result.samples.shape[1]) if i != COLUMN["time_s"]]
    np.testing.assert_array_equal(run.samples[:, exact], result.samples[:, exact])
    # time is stored as integer nanoseconds
    np.testing.assert_allclose(run.column("time_s"), result.column("time_s"), atol=1e-9)
    # events come back typed: kind, step, message and data whole, time to the nanosecond
    key = [(e.step, e.kind, e.message, dict(e.data)) for e in result.events]
    assert [(e.step, e.kind, e.message, dict(e.data)) for e in run.events] == key
    assert {e.kind for e in run.events} >= {EventKind.RUN_STARTED, EventKind.RUN_STOPPED}
    np.testing.assert_allclose(
        [e.time_s for e in run.events], [e.time_s for e in result.events], atol=1e-9
    )


def test_infinite_bound_at_the_funnel_start_is_a_gap_not_a_number(recorded):
    path, _ = recorded
    for chunk in RrdReader(str(path)).stream().filter(content="/error/pitch", has_timeline="time"):
        batch = chunk.to_record_batch()
        steps = batch.column("step").to_pylist()
        if 0 in steps:
            first = batch.column("Scalars:scalars").to_pylist()[steps.index(0)]
            break
    assert first[0] == pytest.approx(0.2) and np.isnan(first[1]) and np.isnan(first[2])


def test_every_recorded_entity_has_a_panel_and_every_panel_shows_a_recorded_entity(recorded):
    """The single-run dashboard and what the writer records, compared on the file itself."""
    path, _ = recorded
    scalars, texts = set(), set()
    for chunk in RrdReader(str(path)).stream():
        names = chunk.to_record_batch().schema.names
        if "Scalars:scalars" in names:
            scalars.add(str(chunk.entity_path))
        if "TextLog:text" in names:
            texts.add(str(chunk.entity_path))
    views = blueprint_views(single_run())
    plots = [str(v.origin) for v in views if isinstance(v, rrb.TimeSeriesView)]
    logs = [str(v.origin) for v in views if isinstance(v, rrb.TextLogView)]
    assert len(plots) + len(logs) == len(views)
    assert sorted(plots) == sorted(scalars)  # one panel per recorded entity, no panel on nothing
    assert logs == ["/events"] and texts == {"/events"}
    assert len({v.name for v in views}) == len(views)  # panel titles tell the panels apart


def test_entity_table_covers_every_signal():
    covered = {c for entity in ENTITIES.values() for c in entity.columns} | {"step", "time_s"}
    assert covered == set(COLUMN)


def test_existing_or_unwritable_targets_are_refused(tmp_path):
    with pytest.raises(RecordingError, match="does not exist"):
        Recorder(tmp_path / "missing" / "x.rrd")
    existing = tmp_path / "x.rrd"
    existing.write_bytes(b"")
    with pytest.raises(RecordingError, match="already exists"):
        Recorder(existing)


def test_a_killed_run_leaves_a_readable_partial_file(tmp_path):
    """SIGKILL mid-run: the file keeps its .partial suffix and holds the flushed samples."""
    target = tmp_path / "killed.rrd"
    script = f"""
import os, signal
from pathlib import Path
from heli_service import config
from heli_service.run.loop import run_experiment
from heli_service.record.writer import Recorder
cfg = config.load(overrides={{"run.duration_s": 3.0, "run.realtime": True,
                             "safety.deadline_miss_budget": 10**6}})  # not under test
rec = Recorder(Path({str(target)!r}), flush_interval_s=0.2)
def progress(done, total):
    if done >= 1500:
        os.kill(os.getpid(), signal.SIGKILL)
run_experiment(cfg, taps=[rec], progress=progress)
"""
    done = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert done.returncode == -9
    partial = tmp_path / "killed.rrd.partial"
    assert partial.exists() and not target.exists()
    run = read_run(partial)
    assert 1000 <= len(run.samples) <= 1500  # at most ~0.2 s + one block lost


def test_a_recording_made_before_the_three_variants_reads_back(tmp_path, monkeypatch):
    """Its config says ``run.global_ppc`` (false: the ablation) and an explicit u_max, as
    recordings made before ``run.variant`` do; it reads back as variant no_ppc."""
    import heli_service.record.writer as writer

    def old_properties(info):
        props = info.to_json()
        data = json.loads(props["config_json"])
        del data["run"]["variant"]
        data["run"]["global_ppc"] = False
        data["controller"]["u_max"] = [24.0, 24.0]
        return {**props, "config_json": json.dumps(data)}

    monkeypatch.setattr(writer, "run_properties", old_properties)
    path = tmp_path / "old.rrd"
    cfg = config.load(overrides={"run.duration_s": 0.2, "run.variant": "no_ppc"})
    result = run_experiment(cfg, taps=[Recorder(path)])
    run = read_run(path)
    assert "global_ppc" in run.properties["config_json"]
    assert run.config.run.variant == "no_ppc" and run.config.controller.u_max == (24.0, 24.0)
    np.testing.assert_array_equal(run.column("e_yaw"), result.column("e_yaw"))
