"""Recordings: written through the real Rerun SDK, verified by its CLI, read back in Python."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun.blueprint as rrb
from conftest import blueprint_views, heli
from rerun.chunk import RrdReader

from dashboards import single_run
from heli_service import __version__, config
from heli_service.errors import RecordingError
from heli_service.record.contract import ENTITIES, entities_of
from heli_service.record.readback import read_run
from heli_service.record.writer import Recorder
from heli_service.run.loop import run_experiment
from heli_service.run.result import RunSummary
from heli_service.schema import COLUMN, EventKind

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
    assert run.result.status == "completed"
    assert run.result.metrics["pitch"]["violations"] == 0


def test_the_result_read_back_is_the_run_s_own_summary(recorded):
    """One result type: what the file holds reads back as the loop's RunSummary (its metrics
    bit for bit, NaN where the loop had NaN), and its JSON round-trips."""
    path, result = recorded
    back = read_run(path).result
    own = result.summary()
    assert back is not None
    assert (back.run_id, back.status, back.reason, back.samples, back.deadline_misses) == (
        own.run_id,
        own.status,
        own.reason,
        own.samples,
        own.deadline_misses,
    )
    assert back.wall_s == own.wall_s and back.outcome is own.outcome is result.outcome
    for axis, values in own.metrics.items():
        for name, value in values.items():
            got = back.metrics[axis][name]
            assert got == value or (math.isnan(value) and math.isnan(got)), (axis, name)
    again = RunSummary.from_json(json.loads(json.dumps(back.to_json())))
    assert again.to_json() == back.to_json()
    legacy = RunSummary.from_properties({"status": "completed", "reason": "-"}, "r")
    assert legacy is not None and legacy.reason == "" and legacy.ended() == "completed"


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
    views = blueprint_views(single_run(entities=entities_of("ppc")))  # the writer's, for ppc
    plots = [str(v.origin) for v in views if isinstance(v, rrb.TimeSeriesView)]
    logs = [str(v.origin) for v in views if isinstance(v, rrb.TextLogView)]
    assert len(plots) + len(logs) == len(views)
    assert sorted(plots) == sorted(scalars)  # one panel per recorded entity, no panel on nothing
    assert logs == ["/events"] and texts == {"/events"}
    assert len({v.name for v in views}) == len(views)  # panel titles tell the panels apart


def test_a_law_without_a_funnel_gets_no_funnel_panel_live_or_recorded():
    """The dashboards of an lqr_i run: no Ψ, ω, NN or decoupling panel; its error panels show
    e alone (the live view's one entity carries ±I too: only e is visible there), and its
    integrators have a panel the seed's runs do not."""
    from dashboards import live_run

    seed, baseline = entities_of("ppc"), entities_of("lqr_i")
    for views in (single_run(entities=baseline), live_run(entities=baseline)):
        names = [v.name for v in blueprint_views(views)]
        assert not any("Ψ" in str(n) or "ω" in str(n) or "NN" in str(n) for n in names), names
        assert any("integrators" in str(n) for n in names)
    errors = [e for e in baseline if e.path.startswith("error/")]
    assert [e.series for e in errors] == [("e_θ",), ("e_φ",)] and not any(e.funnel for e in errors)
    assert "control/integral" not in {e.path for e in seed}
    assert {"ppc/psi", "nn/weight_norm", "control/v_cross"} <= {e.path for e in seed}
    live = blueprint_views(live_run(entities=baseline))
    (pitch_error,) = [v for v in live if str(v.name).startswith("(e) pitch")]
    assert str(pitch_error.name) == "(e) pitch error e_θ [rad], first 2 s"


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


# -- the hard case of issue 11: honest metrics, and where the funnel moved -------------------
HARD_CASE = {
    "run.x0": [0.8, 2.0, 0.0, 0.0],
    "plant.scale.m": 1.15,
    "plant.scale.Kpp": 0.85,
    "plant.scale.Kyy": 0.85,
    "run.duration_s": 6.0,
}


@pytest.fixture(scope="module")
def hard_case(tmp_path_factory):
    """The global-PPC run of the hard case written by ``heli run --record``, its JSON, the
    recording read back, and the same run made in this process."""
    folder = tmp_path_factory.mktemp("hard")
    path = folder / "hard.rrd"
    sets = [
        arg
        for key, value in HARD_CASE.items()
        if key != "run.x0"
        for arg in ("--set", f"{key}={value}")
    ]
    done = heli(
        "run", "--x0", "0.8,2,0,0", *sets, "--record", str(path), "--json", cwd=folder, env=_env()
    )
    assert done.returncode == 0, done.stderr
    live = run_experiment(config.load(overrides=HARD_CASE))
    return json.loads(done.stdout), read_run(path), live, path


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["COLUMNS"] = "120"
    return env


def test_hard_case_breaches_the_original_funnel_that_re_anchoring_hid(hard_case):
    document, run, _, _ = hard_case
    yaw = document["metrics"]["yaw"]
    assert yaw["violations"] >= 1 and yaw["time_in_bound"] < 1.0
    assert yaw["violations_active"] == 0 and yaw["time_in_bound_active"] == 1.0
    assert yaw["funnel_events"] >= 1
    # the same judgement from the recording read back (the config's k_m, λ, ϑ reach it)
    assert run.metrics["yaw"]["violations"] == yaw["violations"]
    assert run.metrics["yaw"]["time_in_bound"] == pytest.approx(yaw["time_in_bound"])
    assert document["outcome"] == str(run.outcome) == "tracked"
    assert document["units"]["energy"] == "V²·s" and document["units"]["iae"] == "rad·s"


def test_new_signals_round_trip_through_heli_run_record(hard_case):
    _, run, live, _ = hard_case
    for name in ("omega_pitch", "omega_yaw", "funnel_clock_pitch", "funnel_clock_yaw"):
        np.testing.assert_array_equal(run.column(name), live.column(name), err_msg=name)
    for name in ("bound_pitch", "bound_yaw"):  # ∞ comes back ∞, beside ω = 1
        np.testing.assert_array_equal(run.column(name), live.column(name), err_msg=name)
    k_m = run.config.controller.k_m
    for axis in ("pitch", "yaw"):
        omega = run.column(f"omega_{axis}")
        assert np.all(np.isfinite(omega)) and np.all((omega > k_m) & (omega <= 1.0))
        unbounded = np.isinf(run.column(f"bound_{axis}"))
        np.testing.assert_array_equal(unbounded, omega == 1.0)


def test_the_funnel_clock_restarts_at_each_re_anchor_event(hard_case):
    _, run, _, _ = hard_case
    law = run.config.controller
    t = run.column("time_s")
    reanchors = {"pitch": [], "yaw": []}
    for event in run.events:
        if event.kind is EventKind.FUNNEL and str(event.data["action"]).startswith("reanchor"):
            reanchors[str(event.data["axis"])].append(event.step)
    assert reanchors["yaw"], "the hard case re-anchors yaw"
    for axis, steps in reanchors.items():
        clock = run.column(f"funnel_clock_{axis}")
        # recompute the clock from the events alone: time since the last re-anchor (or 0);
        # the re-anchoring sample is still on the funnel it was measured against
        start = 0.0
        expected = np.empty_like(t)
        for k in range(len(t)):
            expected[k] = t[k] - start
            if k in steps:
                start = t[k]
        np.testing.assert_allclose(clock, expected, atol=1e-9)
        # and ω of the funnel in force from that clock, by the closed form of DESIGN §2
        omega = (1 - law.k_m) * np.exp(-law.decay * expected) + law.k_m
        # (times come back as integer ns: a clock off by 1e-9 s moves ω by < λ·1e-9)
        np.testing.assert_allclose(run.column(f"omega_{axis}"), omega, rtol=0, atol=1e-8)


def test_each_new_metric_against_a_recomputation_from_the_recorded_samples(hard_case):
    """Plain loops over the samples read back from the .rrd, against the product's metrics."""
    _, run, _, _ = hard_case
    cfg = run.config
    law, settle, band = cfg.controller, cfg.run.settle_s, cfg.run.settling_band_rad
    ts = 1.0 / cfg.run.rate_hz
    t = run.column("time_s")
    n = len(t)
    for axis in ("pitch", "yaw"):
        e, bound = run.column(f"e_{axis}"), run.column(f"bound_{axis}")
        v, u, psi = run.column(f"v_{axis}"), run.column(f"u_{axis}"), run.column(f"psi_{axis}")
        inside_orig = inside_active = episodes_orig = episodes_active = 0
        was_out_orig = was_out_active = False
        energy = max_v = max_u = max_psi = 0.0
        ise_settled = itae_settled = 0.0
        last_outside = -1
        for k in range(n):
            omega = (1 - law.k_m) * math.exp(-law.decay * t[k]) + law.k_m
            original = (
                math.inf
                if omega >= 1
                else math.sqrt(law.vartheta) * omega / math.sqrt(1 - omega**2)
            )
            out_orig, out_active = not abs(e[k]) < original, not abs(e[k]) < bound[k]
            inside_orig += not out_orig
            inside_active += not out_active
            episodes_orig += out_orig and not was_out_orig
            episodes_active += out_active and not was_out_active
            was_out_orig, was_out_active = out_orig, out_active
            held = (t[k + 1] - t[k]) if k + 1 < n else ts
            energy += u[k] ** 2 * held
            max_v, max_u, max_psi = (
                max(max_v, abs(v[k])),
                max(max_u, abs(u[k])),
                max(max_psi, abs(psi[k])),
            )
            if abs(e[k]) > band:
                last_outside = k
            if k > 0 and t[k - 1] >= settle:
                dt = t[k] - t[k - 1]
                ise_settled += 0.5 * (e[k - 1] ** 2 + e[k] ** 2) * dt
                itae_settled += 0.5 * (t[k - 1] * abs(e[k - 1]) + t[k] * abs(e[k])) * dt
        side = math.copysign(1.0, e[0])
        cross = next(k for k in range(n) if side * e[k] <= 0)
        overshoot = max(0.0, max(-side * e[k] for k in range(cross, n)))
        final = max(abs(e[k]) for k in range(n) if t[k] >= max(settle, t[-1] - 5.0))
        m = run.metrics[axis]
        assert m["time_in_bound"] == pytest.approx(inside_orig / n)
        assert m["violations"] == episodes_orig
        assert m["time_in_bound_active"] == pytest.approx(inside_active / n)
        assert m["violations_active"] == episodes_active
        assert m["energy"] == pytest.approx(energy, rel=1e-12)
        assert m["max_abs_v"] == max_v and m["max_abs_u"] == max_u
        assert m["max_abs_psi"] == max_psi
        assert m["settling_time_s"] == pytest.approx(t[last_outside + 1])
        assert m["overshoot"] == pytest.approx(overshoot)
        assert m["ise_settled"] == pytest.approx(ise_settled, rel=1e-9)
        assert m["itae_settled"] == pytest.approx(itae_settled, rel=1e-9)
        assert m["max_abs_e_final"] == final
    assert run.metrics["yaw"]["violations"] >= 1  # the loops above saw the breach too


def test_report_json_of_the_recording_carries_units_and_outcome(hard_case):
    _, _, _, path = hard_case
    done = heli("report", str(path), "--json", cwd=path.parent, env=_env())
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    assert document["outcome"] == {"ppc": "tracked"}
    assert set(document["units"]) == set(document["runs"]["ppc"]["yaw"])
    table = heli("report", str(path), cwd=path.parent, env=_env())
    assert "outcome tracked" in table.stdout and "V²·s" in table.stdout


def test_a_live_view_gets_at_most_its_rate_across_blocks():
    """Thinning keeps the first sample of each 1/rate slice of run time, whatever the blocks."""
    from heli_service.record.live_stream import Thinning
    from heli_service.schema import COLUMN, NAMES

    rows = np.zeros((3000, len(NAMES)))
    rows[:, COLUMN["time_s"]] = np.arange(3000) * 1e-3  # 3 s at 1 kHz
    thin = Thinning(100.0)
    kept = np.concatenate([thin(block) for block in np.array_split(rows, 37)])  # odd blocks
    times = kept[:, COLUMN["time_s"]]
    assert len(kept) == 300
    np.testing.assert_allclose(times, np.arange(300) * 0.01, atol=1e-9)
    assert len(thin(rows[-5:])) == 0  # a repeated tail adds nothing


def test_a_live_view_that_fails_is_dropped_and_the_recording_goes_on(tmp_path, monkeypatch, capsys):
    """A live view whose stream raises mid-run (here its third block) costs the view only:
    the file keeps every sample and ends whole, and stderr says once what happened (before:
    the exception went up through the recorder tap and failed the whole run)."""
    from heli_service.record import live_stream

    class FailingLive:
        def __init__(self, run_id, urls, **settings):
            self.blocks = 0

        def properties(self, name, values):
            pass

        def rows(self, rows):
            self.blocks += 1
            if self.blocks == 3:
                raise RuntimeError("the viewer's proxy went away")

        def event(self, event):
            pass

        def close(self, timeout_s):
            raise AssertionError("a dropped view is not closed")

    monkeypatch.setattr(live_stream, "LiveStream", FailingLive)
    cfg = config.load(overrides={"run.duration_s": 2.0, "recording.block_samples": 250})
    out = tmp_path / "live.rrd"
    recorder = Recorder(out, background=False, stream_urls=("rerun+http://127.0.0.1:9/proxy",))
    result = run_experiment(cfg, taps=[recorder])
    assert result.status == "completed"
    run = read_run(out)
    assert run.result.status == "completed" and len(run.samples) == len(result.samples) == 2000
    warned = [line for line in capsys.readouterr().err.splitlines() if "live view" in line]
    assert warned == [
        "warning: the live view failed and is dropped (RuntimeError: the viewer's proxy went"
        " away); the recording goes on"
    ]


def _blueprint_ranges(path: Path) -> list[tuple[float, float]]:
    """Every panel's y range in the dashboard a recording carries."""
    reader = RrdReader(str(path))
    ranges = []
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        if "ScalarAxis:range" in batch.schema.names:
            ranges += [tuple(r[0]) for r in batch.column("ScalarAxis:range").to_pylist()]
    return ranges


def test_the_voltage_panels_follow_the_plant_s_limits(tmp_path):
    """A plant limited to ±12 V / ±10 V: v is zoomed to ±3·12 V and U to ±1.1·12 V in the
    file's own dashboard, not the seed's ±72 V and ±26 V."""
    path = tmp_path / "v12.rrd"
    cfg = config.load(
        overrides={
            "run.duration_s": 0.1,
            "plant.limits.pitch_v": [-12.0, 12.0],
            "plant.limits.yaw_v": [-10.0, 10.0],
        }
    )
    run_experiment(cfg, taps=[Recorder(path, background=False)])
    ranges = {(round(lo, 9), round(hi, 9)) for lo, hi in _blueprint_ranges(path)}
    assert {(-36.0, 36.0), (-13.2, 13.2), (0.0, 13.2)} <= ranges
    assert not {(-72.0, 72.0), (-26.0, 26.0), (0.0, 26.0)} & ranges
