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
from heli_service.record.contract import ENTITY_TABLE, entities_of
from heli_service.record.readback import read_run, read_runs
from heli_service.schema import EventKind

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
    # the paper's defaults: k_m = 0.03, λ = 1.5, ϑ = 2 rad², 1 kHz
    k_m, decay, vartheta, ts = 0.03, 1.5, 2.0, 1e-3
    for i, axis in enumerate(("pitch", "yaw")):
        te, err = table(f"error/{axis}")
        e, upper = err[:, 0], np.nan_to_num(err[:, 1], nan=np.inf)
        late = te >= settle_s
        outside_active = np.abs(e) >= upper
        omega = (1 - k_m) * np.exp(-decay * te) + k_m
        with np.errstate(divide="ignore"):
            original = np.sqrt(vartheta) * omega / np.sqrt(1 - omega**2)
        outside = np.abs(e) >= original
        held = np.diff(t, append=t[-1] + ts)  # U_k is held until the next sample
        out[axis] = {
            "iae": np.trapezoid(np.abs(e), te),
            "ise": np.trapezoid(e**2, te),
            "itae": np.trapezoid(te * np.abs(e), te),
            "max_abs_e": np.abs(e).max(),
            "rms_e": np.sqrt(np.mean(e**2)),
            "max_abs_e_settled": np.abs(e[late]).max(),
            "time_in_bound": 1.0 - outside.mean(),
            "violations": int(np.sum(np.diff(np.r_[0, outside.astype(int)]) == 1)),
            "time_in_bound_active": 1.0 - outside_active.mean(),
            "violations_active": int(np.sum(np.diff(np.r_[0, outside_active.astype(int)]) == 1)),
            "energy": np.sum(u[:, i] ** 2 * held),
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
    assert metrics["outcome"] == {label: "tracked" for label in VARIANTS}
    assert set(metrics["units"]) == set(metrics["runs"]["ppc"]["pitch"])
    assert "outcome: ppc tracked, no_ppc tracked, classic_ppc tracked" in stdout
    assert "V²·s" in stdout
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


@pytest.fixture(scope="module")
def other_run(tmp_path_factory):
    """A second run on the good run's conditions: the ablation."""
    import os

    folder = tmp_path_factory.mktemp("other")
    done = heli(
        "run",
        "--no-ppc",
        "--duration",
        "2",
        "--record",
        "other.rrd",
        cwd=folder,
        env=dict(os.environ),
    )
    assert done.returncode == 0, done.stderr
    return folder / "other.rrd"


def test_events_survive_a_comparison_of_recordings(good_run, other_run, tmp_path, cli_env):
    """Kinds, steps, messages and data of every event come back from the comparison recording."""
    done = heli(
        "compare", str(good_run), str(other_run), "--record", "gg.rrd", cwd=tmp_path, env=cli_env
    )
    assert done.returncode == 0, done.stderr
    assert "warning" not in done.stderr  # same conditions: nothing to warn about
    runs = read_runs(tmp_path / "gg.rrd")
    assert [run.label for run in runs] == ["ppc", "no_ppc"]
    for run, source in zip(runs, (good_run, other_run), strict=True):
        original = read_run(source).events
        assert {e.kind for e in original} >= {EventKind.RUN_STARTED, EventKind.RUN_STOPPED}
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
    laws = {label: entities_of(label) for label in VARIANTS}  # as the writer gives them
    for view in blueprint_views(comparison(list(VARIANTS), entities=laws)):
        assert str(view.origin) == "/runs"
        shown.update(str(path) for path in view.contents)
    assert len(shown) > 10
    assert shown - {f"/runs/{label}/events" for label in VARIANTS} <= recorded
    compared = {e.path for e in ENTITY_TABLE if e.compared}
    assert {p for p in recorded if p.split("/", 3)[3] in compared} <= shown


def test_bad_labels_and_mixed_options(good_run, other_run, tmp_path, cli_env):
    done = heli("compare", str(good_run), "--labels", "a,b", cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, "--labels names 2 runs")
    done = heli(
        "compare", str(good_run), str(other_run), "--labels", "a/b,c", cwd=tmp_path, env=cli_env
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
            "--variants: no law named 'semi'; the laws here are: ppc, no_ppc",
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


# -- comparisons that check what they compare -------------------------------------------------
def test_one_run_or_the_same_run_twice_is_refused(good_run, other_run, tmp_path, cli_env):
    done = heli("compare", str(good_run), cwd=tmp_path, env=cli_env)
    assert done.returncode == 2
    assert_one_line_error(done, "two runs at least, got 1")
    # the same file under two spellings: the resolved path is the same
    again = Path("..") / good_run.parent.name / good_run.name
    done = heli("compare", good_run.name, str(again), cwd=good_run.parent, env=cli_env)
    assert done.returncode == 2
    assert_one_line_error(done, "given twice")
    done = heli("report", str(good_run), str(good_run), cwd=tmp_path, env=cli_env)
    assert done.returncode == 2
    assert_one_line_error(done, "given twice")
    # the same run in two files: its recording and a comparison recording made from it
    done = heli(
        "compare", str(good_run), str(other_run), "--record", "go.rrd", cwd=tmp_path, env=cli_env
    )
    assert done.returncode == 0, done.stderr
    run_id = read_run(good_run).properties["run_id"]
    for command in ("compare", "report"):
        done = heli(command, str(good_run), "go.rrd", cwd=tmp_path, env=cli_env)
        assert done.returncode == 2
        assert_one_line_error(done, f"run {run_id} is given twice")
    assert not (tmp_path / "recordings").exists()  # refused before anything was written


@pytest.fixture(scope="module")
def two_rates(tmp_path_factory):
    """A 1 s ppc run at 1000 Hz and a 1 s no_ppc run at 500 Hz, seed 3."""
    import os

    folder = tmp_path_factory.mktemp("rates")
    env = dict(os.environ)
    for args in (
        ("--record", "fast.rrd"),
        ("--no-ppc", "--rate", "500", "--seed", "3", "--record", "slow.rrd"),
    ):
        done = heli("run", "--duration", "1", *args, cwd=folder, env=env)
        assert done.returncode == 0, done.stderr
    return folder


def test_differing_rates_are_compared_after_one_warning_with_the_diff(two_rates, tmp_path, cli_env):
    fast, slow = two_rates / "fast.rrd", two_rates / "slow.rrd"
    done = heli(
        "compare", str(fast), str(slow), "--record", "fs.rrd", "--json", cwd=tmp_path, env=cli_env
    )
    assert done.returncode == 0, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: "), done.stderr
    assert "run.rate_hz (ppc: 1000, no_ppc: 500)" in lines[0]
    assert "run.seed (ppc: 0, no_ppc: 3)" in lines[0]
    assert "duration" not in lines[0]  # both last 1 s
    document = json.loads(done.stdout)
    assert document["config_diff"]["run.rate_hz"] == {"ppc": 1000.0, "no_ppc": 500.0}
    assert document["config_diff"]["run.seed"] == {"ppc": 0, "no_ppc": 3}
    assert "run.duration_s" not in document["config_diff"]
    assert {"run.rate_hz", "run.seed"} <= set(document["conditions_differ"])
    # every key of the diff differs in the recorded configs, and no other key does
    configs = [json.loads(read_run(p).properties["config_json"]) for p in (fast, slow)]

    def flat(tree, prefix=""):
        for key, value in tree.items():
            name = f"{prefix}{key}"
            if isinstance(value, dict):
                yield from flat(value, f"{name}.")
            else:
                yield name, value

    a, b = (dict(flat(c)) for c in configs)
    assert set(document["config_diff"]) == {k for k in a if a[k] != b[k]}
    # the same in the text table, and in the report of the two files: one side-by-side table
    text = heli("report", str(fast), str(slow), cwd=tmp_path, env=cli_env)
    assert text.returncode == 0, text.stderr
    assert text.stderr.count("warning: ") == 1
    assert text.stdout.count("┏") == 2  # the metrics side by side, then the config differences
    header = next(line for line in text.stdout.splitlines() if "metric" in line)
    assert "ppc" in header and "no_ppc" in header and "no_ppc/ppc" in header
    row = next(line for line in text.stdout.splitlines() if "run.rate_hz *" in line)
    assert "1000.0" in row and "500.0" in row


def test_report_json_says_how_each_run_ended_and_under_which_conditions(two_rates, cli_env):
    done = heli("report", "fast.rrd", "slow.rrd", "--json", cwd=two_rates, env=cli_env)
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    info = document["info"]
    assert list(info) == ["ppc", "no_ppc"]
    slow = info["no_ppc"]
    assert (slow["status"], slow["reason"], slow["variant"]) == ("completed", "", "no_ppc")
    assert (slow["seed"], slow["rate_hz"], slow["duration_s"]) == (3, 500.0, 1.0)
    assert slow["x0"] == [0.2, 0.2, 0.2, 0.2]  # the default
    assert slow["samples"] == 500 and slow["deadline_misses"] == 0
    recorded = json.loads(read_run(two_rates / "slow.rrd").properties["config_json"])
    assert slow["config"] == recorded
    assert info["ppc"]["config"]["run"]["rate_hz"] == 1000.0
    assert document["status"] == {"ppc": "completed", "no_ppc": "completed"}
    for label in info:
        if "outcome" in document["runs"][label]:  # the metrics' own verdict, passed through
            assert info[label]["outcome"] == document["runs"][label]["outcome"]


def test_counts_in_the_paper_comparison_are_differences(direct):
    folder, stdout, metrics = direct
    for axis in ("pitch", "yaw"):
        runs = metrics["runs"]
        for name in ("violations", "funnel_events"):
            expected = runs["no_ppc"][axis][name] - runs["ppc"][axis][name]
            assert metrics["differences"]["no_ppc"][axis][name] == expected
            assert name not in metrics["ratios"]["no_ppc"][axis]
        iae = runs["no_ppc"][axis]["iae"] / runs["ppc"][axis]["iae"]
        assert metrics["ratios"]["no_ppc"][axis]["iae"] == pytest.approx(iae, rel=1e-12)
    rows = [line for line in stdout.splitlines() if "funnel_events" in line]
    assert len(rows) == 2
    for row, axis in zip(rows, ("pitch", "yaw"), strict=True):
        for label, column in (("no_ppc", -3), ("classic_ppc", -2)):  # …, x/ppc columns last
            difference = metrics["differences"][label][axis]["funnel_events"]
            said = "0" if difference == 0 else f"{difference:+d}"
            assert row.split("│")[column].strip() == said


def _constructed(label: str, metrics: dict, deadline_misses: int = 0, **run):
    """A run made up for the test: its metrics given, not computed."""
    from heli_service import config
    from heli_service.record.readback import RecordedRun
    from heli_service.run.result import RunSummary
    from heli_service.schema import WIDTH, Status

    overrides = {f"run.{key}": value for key, value in run.items()}
    return RecordedRun(
        label=label,
        samples=np.zeros((0, WIDTH)),
        events=[],
        properties={"run_id": f"id-{label}", "variant": label},
        result=RunSummary(f"id-{label}", Status.COMPLETED, deadline_misses=deadline_misses),
        config=config.load(overrides=overrides),
        loop_metrics=metrics,
    )


def test_known_counts_are_differences_and_zero_denominators_are_not_numbers():
    from rich.console import Console

    from heli_service.cli.view import comparison_table
    from heli_service.record.compare import metrics_document

    def axis(violations, funnel_events, iae, saturated):
        return {
            "iae": iae,
            "violations": violations,
            "funnel_events": funnel_events,
            "saturated_fraction": saturated,
        }

    a = _constructed("a", {"pitch": axis(0, 1, 0.0, 0.0), "yaw": axis(3, 0, 2.0, 0.5)}, 4)
    b = _constructed("b", {"pitch": axis(0, 0, 0.5, 0.0), "yaw": axis(0, 9, 1.0, 0.25)}, 7)
    document = metrics_document([a, b])
    assert document["differences"]["b"]["pitch"] == {"violations": 0, "funnel_events": -1}
    assert document["differences"]["b"]["yaw"] == {"violations": -3, "funnel_events": 9}
    assert document["differences"]["b"]["deadline_misses"] == 3
    # 0.5/0 and 0/0 are not numbers (not ∞, not 1); 1/2 and 0.25/0.5 are
    assert document["ratios"]["b"]["pitch"] == {"iae": None, "saturated_fraction": None}
    assert document["ratios"]["b"]["yaw"] == {"iae": 0.5, "saturated_fraction": 0.5}
    console = Console(record=True, width=200)
    console.print(comparison_table(document))
    cells = {
        tuple(cell.strip() for cell in line.split("│")[1:3]): line.split("│")[-2].strip()
        for line in console.export_text().splitlines()
        if line.startswith("│")
    }
    assert cells[("yaw", "violations")] == "-3"
    assert cells[("yaw", "funnel_events")] == "+9"
    assert cells[("pitch", "violations")] == "0"
    assert cells[("pitch", "iae")] == "n/a"
    assert cells[("pitch", "saturated_fraction")] == "n/a"
    assert cells[("yaw", "iae")] == "0.5"
    assert cells[("run", "deadline_misses")] == "+3"


def test_titles_state_only_the_conditions_the_runs_share():
    from heli_service.record.compare import figure_title

    metrics = {"pitch": {}, "yaw": {}}
    same = [_constructed(label, metrics, duration_s=5.0) for label in ("a", "b")]
    assert figure_title(same) == (
        "a vs b — x0 = [0.2, 0.2, 0.2, 0.2], 5 s at 1000 Hz; sine reference; plant = model"
    )
    rates = [
        _constructed("a", metrics, duration_s=20.0),
        _constructed("b", metrics, duration_s=20.0, rate_hz=500.0),
    ]
    title = figure_title(rates)
    assert "20 s" in title and "rates differ" in title and "Hz" not in title
    both = [
        _constructed("a", metrics, duration_s=20.0),
        _constructed("b", metrics, duration_s=5.0, rate_hz=500.0, x0=[0.1, 0, 0, 0]),
    ]
    title = figure_title(both)
    assert "durations and rates differ" in title and "x0 differs" in title
    assert "20 s" not in title and "1000" not in title
