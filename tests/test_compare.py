"""``heli compare`` and ``heli report`` through the real CLI, checked independently."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_line_error, blueprint_views, heli
from rerun.chunk import RrdReader

from dashboards import comparison
from heli_service.record.contract import ENTITY_TABLE
from heli_service.record.readback import read_run, read_runs
from heli_service.run.schema import EventKind

RERUN = str(Path(sys.executable).with_name("rerun"))
VARIANTS = ("ppc", "no_ppc", "classic_ppc")  #: what a comparison runs by default


@pytest.fixture(scope="module")
def direct(tmp_path_factory):
    """The paper scenario compared directly (all three variants): recording, figure, metrics."""
    import os

    folder = tmp_path_factory.mktemp("compare")
    env = dict(os.environ)
    done = heli(
        "compare",
        "--record",
        "c.rrd",
        "--figure",
        "c.png",
        "--metrics",
        "m.json",
        cwd=folder,
        env=env,
    )
    assert done.returncode == 0, done.stderr
    return folder, done.stdout, json.loads((folder / "m.json").read_text())


def _independent_metrics(
    path: Path, label: str, settle_s: float = 2.0
) -> dict[str, dict[str, float]]:
    """Metrics straight from the comparison recording's chunks, written apart from the project."""
    series: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for chunk in RrdReader(str(path)).stream():
        entity = str(chunk.entity_path)
        if not entity.startswith(f"/runs/{label}/"):
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names or "time" not in batch.schema.names:
            continue
        t = np.array([v.value for v in batch.column("time")], dtype=float) * 1e-9
        values = np.array(batch.column("Scalars:scalars").to_pylist(), dtype=float)
        series.setdefault(entity.removeprefix(f"/runs/{label}/"), []).append((t, values))

    def table(name):
        parts = sorted(series[name], key=lambda p: p[0][0])
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    out = {}
    t, v = table("control/v")
    _, u = table("control/u")
    for i, axis in enumerate(("pitch", "yaw")):
        te, err = table(f"error/{axis}")
        e, upper = err[:, 0], np.nan_to_num(err[:, 1], nan=np.inf)
        late = te >= settle_s
        outside = np.abs(e) >= upper
        out[axis] = {
            "iae": np.trapezoid(np.abs(e), te),
            "ise": np.trapezoid(e**2, te),
            "itae": np.trapezoid(te * np.abs(e), te),
            "max_abs_e": np.abs(e).max(),
            "rms_e": np.sqrt(np.mean(e**2)),
            "max_abs_e_settled": np.abs(e[late]).max(),
            "time_in_bound": 1.0 - outside.mean(),
            "violations": int(np.sum(np.diff(np.r_[0, outside.astype(int)]) == 1)),
            "energy": np.trapezoid(u[:, i] ** 2, t),
            "saturated_fraction": np.mean(u[:, i] != v[:, i]),
        }
    return out


def test_direct_comparison_writes_recording_figure_and_table(direct):
    folder, stdout, metrics = direct
    assert list(metrics["runs"]) == list(VARIANTS) and "infeasible" not in metrics
    assert {
        "iae",
        "ise",
        "itae",
        "max_abs_e",
        "rms_e",
        "time_in_bound",
        "violations",
        "funnel_events",
        "energy",
        "saturated_fraction",
    } <= set(metrics["runs"]["ppc"]["pitch"])
    assert "no_ppc/ppc" in stdout and "classic_ppc/ppc" in stdout
    assert "saturated_fraction" in stdout
    png = (folder / "c.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 50_000
    verify = subprocess.run(
        [RERUN, "rrd", "verify", str(folder / "c.rrd")], capture_output=True, timeout=60
    )
    assert verify.returncode == 0, verify.stderr


def test_metrics_recomputed_from_the_comparison_recording_agree(direct):
    folder, _, metrics = direct
    for label in VARIANTS:
        mine = _independent_metrics(folder / "c.rrd", label)
        for axis, values in mine.items():
            for name, value in values.items():
                reported = metrics["runs"][label][axis][name]
                assert reported == pytest.approx(value, rel=1e-6, abs=1e-12), (label, axis, name)


def test_comparison_recording_holds_every_contract_path_per_run(direct):
    folder, _, _ = direct
    entities = {str(c.entity_path) for c in RrdReader(str(folder / "c.rrd")).stream()}
    for label in VARIANTS:
        for sub in (
            "tracking/pitch",
            "tracking/yaw",
            "error/pitch",
            "error/yaw",
            "control/v",
            "control/u",
            "nn/weight_norm",
            "adaptive/xi_hat",
            "ppc/psi",
            "timing",
            "events",
        ):
            assert f"/runs/{label}/{sub}" in entities


def test_comparison_of_recordings_equals_the_direct_comparison(direct, tmp_path, cli_env):
    _, _, metrics = direct
    for name, flag in (("a.rrd", "--ppc"), ("b.rrd", "--no-ppc")):
        done = heli("run", flag, "--record", name, cwd=tmp_path, env=cli_env)
        assert done.returncode == 0, done.stderr
    done = heli("run", "--variant", "classic_ppc", "--record", "c.rrd", cwd=tmp_path, env=cli_env)
    assert done.returncode == 0, done.stderr
    done = heli(
        "compare",
        "a.rrd",
        "b.rrd",
        "c.rrd",
        "--metrics",
        "m.json",
        "--record",
        "ab.rrd",
        cwd=tmp_path,
        env=cli_env,
    )
    assert done.returncode == 0, done.stderr
    again = json.loads((tmp_path / "m.json").read_text())
    assert list(again["runs"]) == list(VARIANTS)
    for label in VARIANTS:
        for axis in ("pitch", "yaw"):
            for name, value in metrics["runs"][label][axis].items():
                assert again["runs"][label][axis][name] == pytest.approx(value, rel=1e-9, abs=1e-15)
    # report on the comparison recording lists both runs with the same numbers
    done = heli("report", "ab.rrd", "--json", cwd=tmp_path, env=cli_env)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["runs"] == again["runs"]


def test_report_of_one_run_matches_the_run(tmp_path, cli_env):
    done = heli("run", "--duration", "3", "--record", "r.rrd", "--json", cwd=tmp_path, env=cli_env)
    live = json.loads(done.stdout)["metrics"]
    done = heli("report", "r.rrd", "--json", cwd=tmp_path, env=cli_env)
    assert done.returncode == 0, done.stderr
    read = json.loads(done.stdout)["runs"]["ppc"]
    for axis in live:
        for name, value in live[axis].items():
            assert read[axis][name] == pytest.approx(value, rel=1e-9, abs=1e-15)
    text = heli("report", "r.rrd", cwd=tmp_path, env=cli_env)
    assert "r.rrd: ppc — completed" in text.stdout


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    import os

    folder = tmp_path_factory.mktemp("good")
    done = heli("run", "--duration", "2", "--record", "good.rrd", cwd=folder, env=dict(os.environ))
    assert done.returncode == 0, done.stderr
    return folder / "good.rrd"


def _make_bad(kind: str, folder: Path, good: Path) -> Path:
    path = folder / f"{kind}.rrd"
    if kind == "missing":
        return path
    if kind == "truncated":
        data = good.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "not_rerun":
        path.write_text("θ,φ\n0.1,0.2\n")
    elif kind == "not_heli":
        import rerun as rr

        rec = rr.RecordingStream("someone_else")
        rec.save(str(path))
        rec.log("x", rr.Scalars(1.0))
        rec.flush()
        rec.disconnect()
    elif kind == "partial":
        path = folder / "p.rrd.partial"
        path.write_bytes(good.read_bytes())
    return path


@pytest.mark.parametrize(
    "kind, needle",
    [
        ("missing", "does not exist"),
        ("truncated", "truncated"),
        ("not_rerun", "cannot be read as a Rerun recording"),
        ("not_heli", "not a heli run recording"),
        ("partial", "unfinished recording"),
    ],
)
def test_bad_recordings_are_refused(kind, needle, good_run, tmp_path, cli_env):
    bad = _make_bad(kind, tmp_path, good_run)
    done = heli("compare", str(good_run), str(bad), cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, str(bad), needle)
    assert (
        not list((tmp_path / "recordings").glob("*"))
        if (tmp_path / "recordings").exists()
        else True
    )
    done = heli("report", str(bad), cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, needle)


def test_events_survive_a_comparison_of_recordings(good_run, tmp_path, cli_env):
    """Kinds, steps, messages and data of every event come back from the comparison recording."""
    done = heli(
        "compare", str(good_run), str(good_run), "--record", "gg.rrd", cwd=tmp_path, env=cli_env
    )
    assert done.returncode == 0, done.stderr
    original = read_run(good_run).events
    assert {e.kind for e in original} >= {
        EventKind.RUN_STARTED,
        EventKind.SATURATION,
        EventKind.RUN_STOPPED,
    }
    runs = read_runs(tmp_path / "gg.rrd")
    assert [run.label for run in runs] == ["ppc", "ppc_2"]
    for run in runs:
        assert [(e.step, e.kind, e.message, dict(e.data)) for e in run.events] == [
            (e.step, e.kind, e.message, dict(e.data)) for e in original
        ]
        np.testing.assert_allclose(
            [e.time_s for e in run.events], [e.time_s for e in original], atol=1e-9
        )


def test_comparison_dashboard_shows_what_the_comparison_recorded(direct):
    """Every panel's contents are recorded entities; every compared entity of each run has one."""
    folder, _, _ = direct
    recorded = {
        str(c.entity_path)
        for c in RrdReader(str(folder / "c.rrd")).stream()
        if "Scalars:scalars" in c.to_record_batch().schema.names
    }
    shown = set()
    for view in blueprint_views(comparison(list(VARIANTS))):
        assert str(view.origin) == "/runs"
        shown.update(str(path) for path in view.contents)
    assert len(shown) > 10
    assert shown - {f"/runs/{label}/events" for label in VARIANTS} <= recorded
    compared = {e.path for e in ENTITY_TABLE if e.compared}
    assert {p for p in recorded if p.split("/", 3)[3] in compared} <= shown


def test_bad_labels_and_mixed_options(good_run, tmp_path, cli_env):
    done = heli("compare", str(good_run), "--labels", "a,b", cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, "--labels names 2 runs")
    done = heli(
        "compare", str(good_run), str(good_run), "--labels", "a/b,c", cwd=tmp_path, env=cli_env
    )
    assert_one_line_error(done, "label 'a/b'")
    done = heli("compare", str(good_run), "--duration", "3", cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, "apply only when no recordings")
    done = heli("compare", str(good_run), "--variants", "ppc", cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, "apply only when no recordings")


def test_compare_runs_the_variants_asked_for(tmp_path, cli_env):
    done = heli(
        "compare",
        "--variants",
        "ppc,classic_ppc",
        "--duration",
        "2",
        "--json",
        cwd=tmp_path,
        env=cli_env,
    )
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    assert list(document["runs"]) == ["ppc", "classic_ppc"]
    assert list(document["ratios"]) == ["classic_ppc"] and document["ratios_to"] == "ppc"
    runs = read_runs(tmp_path / document["recording"])
    assert [run.label for run in runs] == ["ppc", "classic_ppc"]
    assert [run.config.run.variant for run in runs] == ["ppc", "classic_ppc"]
    assert [len(run.samples) for run in runs] == [2000, 2000]
    # the recorded bound of each run is its own law's funnel: I(ω) starts at ∞, ρ(t) at ρ0
    assert [run.column("bound_yaw")[0] for run in runs] == [np.inf, 0.5]


def test_an_infeasible_variant_is_shown_and_the_others_go_on(tmp_path, cli_env):
    done = heli(
        "compare",
        "--x0",
        "-0.7,3,0,0",
        "--duration",
        "1",
        "--metrics",
        "m.json",
        cwd=tmp_path,
        env=cli_env,
    )
    assert done.returncode == 0, done.stderr
    document = json.loads((tmp_path / "m.json").read_text())
    assert list(document["runs"]) == ["ppc", "no_ppc"]
    assert list(document["infeasible"]) == ["classic_ppc"]
    assert document["infeasible"]["classic_ppc"].startswith("classic_ppc cannot start: |e(0)|")
    assert "classic_ppc: infeasible (classic_ppc cannot start" in " ".join(done.stdout.split())
    alone = heli(
        "compare",
        "--x0",
        "-0.7,3,0,0",
        "--duration",
        "1",
        "--variants",
        "classic_ppc",
        cwd=tmp_path,
        env=cli_env,
    )
    assert alone.returncode == 1
    assert_one_line_error(alone, "classic_ppc cannot start")


@pytest.mark.parametrize(
    "args, needle",
    [
        (
            ["--variants", "ppc,semi"],
            "--variants: unknown variant 'semi'; use some of: ppc, no_ppc",
        ),
        (["--variants", "ppc,ppc"], "--variants names a variant twice"),
        (["--variants", "ppc,no_ppc", "--labels", "a,b,c"], "--labels needs 2 labels"),
        (["--labels", "a,b"], "--labels needs 3 labels"),
    ],
)
def test_bad_variants(args, needle, tmp_path, cli_env):
    done = heli("compare", *args, "--duration", "0.1", cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, needle)
    assert done.returncode == 2
