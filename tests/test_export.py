"""``heli export`` (CSV, Parquet, .mat) and ``heli_service.load``, on a real recording."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import assert_one_line_error, heli
from rerun.chunk import RrdReader

import heli_service
from heli_service.core.kernels.layout import OWN_SIGNALS
from heli_service.record.readback import read_run
from heli_service.schema import COLUMN, NAMES, UNITS, EventKind

#: what a built-in law's run exports: every signal but the columns of a plug-in's own
EXPORTED = tuple(name for name in NAMES if name not in OWN_SIGNALS)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 1 s run recorded by the CLI, and what its ``--json`` said."""
    import os

    folder = tmp_path_factory.mktemp("export")
    done = heli(
        "run", "--duration", "1", "--record", "x.rrd", "--json", cwd=folder, env=dict(os.environ)
    )
    assert done.returncode == 0, done.stderr
    return folder / "x.rrd", json.loads(done.stdout)


def _export(path, fmt, *args, env):
    return heli("export", path.name, "--format", fmt, *args, cwd=path.parent, env=env)


def test_csv_reads_back_equal_to_the_recording(recorded, cli_env):
    path, _ = recorded
    done = _export(path, "csv", "--force", env=cli_env)
    assert done.returncode == 0, done.stderr
    samples = read_run(path).samples
    with path.with_suffix(".csv").open(newline="") as file:
        rows = list(csv.reader(file))
    assert tuple(rows[0]) == EXPORTED
    units = dict(zip(rows[0], rows[1], strict=True))  # the second header line
    assert (units["pitch"], units["yaw_rate"], units["u_pitch"], units["time_s"]) == (
        "rad", "rad/s", "V", "s",
    )  # fmt: skip
    assert (units["integral_yaw"], units["psi_pitch"], units["step"]) == ("rad·s", "1", "1")
    table = np.array([[float(cell) for cell in row] for row in rows[2:]])
    samples = samples[:, [COLUMN[name] for name in EXPORTED]]
    assert table.shape == samples.shape == (1000, len(EXPORTED))
    np.testing.assert_array_equal(table, samples)  # repr round-trips every float exactly
    assert np.isinf(table[0, EXPORTED.index("bound_yaw")])  # the funnel starts at ∞


def test_parquet_reads_back_equal_with_events_and_config(recorded, cli_env):
    import pyarrow.parquet as pq

    path, _ = recorded
    done = _export(path, "parquet", "--force", env=cli_env)
    assert done.returncode == 0, done.stderr
    run = read_run(path)
    table = pq.read_table(path.with_suffix(".parquet"))
    assert tuple(table.column_names) == EXPORTED
    for name in EXPORTED:
        np.testing.assert_array_equal(table.column(name).to_numpy(), run.column(name), name)
        assert table.schema.field(name).metadata[b"unit"].decode() == UNITS[name]
    assert table.schema.field("bound_yaw").metadata == {b"unit": b"rad"}
    meta = table.schema.metadata
    assert json.loads(meta[b"heli.config"]) == json.loads(run.properties["config_json"])
    events = json.loads(meta[b"heli.events"])
    assert [(e["step"], e["kind"]) for e in events] == [(e.step, str(e.kind)) for e in run.events]


def test_mat_reads_back_equal_with_events_and_config(recorded, cli_env):
    from scipy.io import loadmat

    path, _ = recorded
    done = _export(path, "mat", "--force", env=cli_env)
    assert done.returncode == 0, done.stderr
    run = read_run(path)
    mat = loadmat(path.with_suffix(".mat"))
    for name in EXPORTED:
        assert mat[name].shape == (len(run.samples), 1), name
        np.testing.assert_array_equal(mat[name].ravel(), run.column(name), name)
    assert json.loads(str(mat["config_json"][0])) == json.loads(run.properties["config_json"])
    units = mat["units"][0, 0]
    assert {name: str(units[name][0]) for name in EXPORTED} == {n: UNITS[n] for n in EXPORTED}
    events = mat["events"][0, 0]
    kinds = [str(cell[0]) for cell in events["kind"].ravel()]
    assert kinds == [str(e.kind) for e in run.events]
    np.testing.assert_array_equal(events["step"].ravel(), [e.step for e in run.events])


def test_existing_targets_bad_formats_and_comparisons_are_one_line(recorded, tmp_path, cli_env):
    path, _ = recorded
    out = tmp_path / "mine.csv"
    done = heli(
        "export", str(path), "--format", "csv", "--out", str(out), cwd=tmp_path, env=cli_env
    )
    assert done.returncode == 0 and out.exists(), done.stderr
    out.write_text("old")
    done = heli(
        "export", str(path), "--format", "csv", "--out", str(out), cwd=tmp_path, env=cli_env
    )
    assert done.returncode == 2
    assert_one_line_error(done, "already exists", "--force")
    assert out.read_text() == "old"
    done = heli(
        "export",
        str(path),
        "--format",
        "CSV",
        "--out",
        str(out),
        "--force",
        cwd=tmp_path,
        env=cli_env,
    )
    assert done.returncode == 0, done.stderr
    assert out.read_text().startswith("step,time_s,")
    done = heli("export", str(path), "--format", "xlsx", cwd=tmp_path, env=cli_env)
    assert done.returncode == 2
    assert_one_line_error(done, "xlsx", "csv", "parquet", "mat")
    done = heli("export", str(tmp_path / "none.rrd"), "--format", "csv", cwd=tmp_path, env=cli_env)
    assert done.returncode == 2
    assert_one_line_error(done, "does not exist")
    assert list(tmp_path.glob(".*writing")) == []


def test_a_comparison_recording_exports_the_run_it_is_told(recorded, tmp_path, cli_env):
    path, _ = recorded
    done = heli(
        "run", "--no-ppc", "--duration", "1", "--record", "b.rrd", cwd=tmp_path, env=cli_env
    )
    assert done.returncode == 0, done.stderr
    done = heli("compare", str(path), "b.rrd", "--record", "ab.rrd", cwd=tmp_path, env=cli_env)
    assert done.returncode == 0, done.stderr
    done = heli("export", "ab.rrd", "--format", "csv", cwd=tmp_path, env=cli_env)
    assert done.returncode == 2
    assert_one_line_error(done, "comparison of 2 runs", "ppc", "no_ppc", "--run")
    done = heli(
        "export", "ab.rrd", "--format", "parquet", "--run", "no_ppc", cwd=tmp_path, env=cli_env
    )
    assert done.returncode == 0, done.stderr
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "ab.parquet")
    np.testing.assert_array_equal(
        table.column("e_yaw").to_numpy(), read_run(tmp_path / "b.rrd").column("e_yaw")
    )


# -- the notebook entry -------------------------------------------------------------------
def _raw_error(path, axis: str) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and e of one axis straight from the file's chunks (apart from the reader)."""
    parts = []
    for chunk in RrdReader(str(path)).stream():
        if str(chunk.entity_path) != f"/error/{axis}":
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        t = np.array([v.value for v in batch.column("time")], dtype=float) * 1e-9
        values = np.array(batch.column("Scalars:scalars").to_pylist(), dtype=float)
        parts.append((t, values[:, 0]))
    parts.sort(key=lambda p: p[0][0])
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def test_load_gives_signals_events_config_and_metrics(recorded):
    path, said = recorded
    run = heli_service.load(path)
    assert tuple(run.signals) == EXPORTED
    assert all(len(values) == said["samples"] for values in run.signals.values())
    for axis in ("pitch", "yaw"):
        t, e = _raw_error(path, axis)
        np.testing.assert_array_equal(run.signals[f"e_{axis}"], e)
        np.testing.assert_array_equal(run.signals["time_s"], t)
        assert run.metrics[axis]["iae"] == pytest.approx(np.trapezoid(np.abs(e), t), rel=1e-12)
        for name, value in said["metrics"][axis].items():  # the loop's own, as `heli run` said
            mine = run.metrics[axis][name]
            if value is None:  # JSON's null for NaN (no sample after settle_s in a 1 s run)
                assert mine != mine, name
            else:
                assert mine == pytest.approx(value, rel=1e-9, abs=1e-15), name
    kinds = [e.kind for e in run.events]
    assert kinds[0] is EventKind.RUN_STARTED and kinds[-1] is EventKind.RUN_STOPPED
    assert run.config.run.duration_s == 1.0 and run.config.run.rate_hz == 1000.0
    assert run.result.status == "completed"
    assert run.properties["run_id"] == said["run_id"]


def test_load_of_a_comparison_names_its_runs_and_the_import_stays_light(tmp_path):
    from heli_service.errors import ConfigError

    with pytest.raises(ConfigError, match="holds no run 'nope'"):
        heli_service.load(_one_run(tmp_path), run="nope")
    code = "import sys, heli_service; print(sorted(m for m in ('rerun', 'numpy', 'matplotlib') if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def _one_run(folder):
    from heli_service import config
    from heli_service.record.writer import Recorder
    from heli_service.run.loop import run_experiment

    path = folder / "one.rrd"
    run_experiment(config.load(overrides={"run.duration_s": 0.2}), taps=[Recorder(path)])
    return path


def test_the_format_is_out_s_suffix_unless_given_and_a_contradiction_is_refused(
    recorded, tmp_path, cli_env
):
    """``--out run.parquet`` alone writes Parquet; ``--format csv --out run.parquet`` is one
    line and writes nothing; no format and no suffix that names one says how to give it."""
    path, _ = recorded

    def export(*args: str):
        return heli("export", str(path), *args, cwd=tmp_path, env=cli_env)

    done = export("--out", str(tmp_path / "run.parquet"))
    assert done.returncode == 0, done.stderr
    import pyarrow.parquet as pq

    assert pq.read_table(tmp_path / "run.parquet").num_rows > 0
    done = export("--out", str(tmp_path / "other.parquet"), "--format", "csv")
    assert_one_line_error(done, "suffix .parquet but --format is csv", "other.csv")
    assert not (tmp_path / "other.parquet").exists()
    assert_one_line_error(export("--out", str(tmp_path / "run.txt")), "give --format")
    assert_one_line_error(export(), "which format? no --out")


def test_a_notebook_loads_a_run_as_a_dataframe_and_many_runs_as_one_table(recorded, tmp_path):
    """``load(path).to_dataframe()``: the samples by name, units in ``attrs``; ``load_many``
    of a folder: a row per run with its typed end and its recorded metrics (issue 27.3)."""
    import shutil

    import heli_service
    from heli_service.errors import RecordingError

    path, said = recorded
    run = heli_service.load(path)
    frame = run.to_dataframe()
    assert list(frame.columns) == list(EXPORTED) and len(frame) == len(run.samples)
    np.testing.assert_array_equal(frame["e_pitch"].to_numpy(), run.column("e_pitch"))
    assert frame.attrs["units"]["pitch_rate"] == "rad/s"
    shutil.copy(path, tmp_path / "a.rrd")
    done = heli(
        "run", "--variant", "lqr_i", "--duration", "0.5", "--record", "b.rrd",
        cwd=tmp_path, env=dict(__import__("os").environ),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    table = heli_service.load_many(tmp_path)
    assert [row["variant"] for row in table] == ["ppc", "lqr_i"]
    first = table.rows[0]
    assert first["status"] == "completed" and first["reason"] is None
    assert first["samples"] == 1000 and first["duration_s"] == 1.0
    assert first["pitch.max_abs_e"] == said["metrics"]["pitch"]["max_abs_e"]
    assert "pitch.time_in_bound" not in table.rows[1]  # lqr_i: no funnel metrics
    frame = table.to_dataframe()
    assert list(frame["variant"]) == ["ppc", "lqr_i"] and frame["samples"].tolist() == [1000, 500]
    with pytest.raises(RecordingError, match="is not a folder"):
        heli_service.load_many(str(tmp_path / "a.rrd"))
