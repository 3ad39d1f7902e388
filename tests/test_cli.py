"""The real ``heli`` CLI: happy paths and every bad-input path of the run command."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_line_error, heli, heli_exe
from typer.testing import CliRunner

from heli_service.cli.app import app
from heli_service.record.readback import read_run
from heli_service.schema import COLUMN, law_signals

runner = CliRunner()


def test_run_json_through_cli_runner():
    result = runner.invoke(app, ["run", "--duration", "1", "--no-record", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["status"] == "completed" and data["samples"] == 1000
    assert data["recording"] is None
    assert set(data["metrics"]) == {"pitch", "yaw"}
    assert set(data["units"]) == set(data["metrics"]["yaw"]) and data["units"]["ise"] == "rad²·s"
    # judged on the last 5 s, which for a 1 s run is all of it, the 0.2 rad start included
    assert data["outcome"] == "unjudged"  # 1 s: shorter than run.settle_s


def test_default_run_writes_a_recording_and_prints_the_table(tmp_path, cli_env):
    done = heli("run", cwd=tmp_path, env=cli_env)
    assert done.returncode == 0, done.stderr
    files = list((tmp_path / "recordings").glob("*.rrd"))
    assert len(files) == 1 and "-ppc-" in files[0].name
    for metric in ("iae", "max_abs_e_settled", "time_in_bound", "saturated_fraction"):
        assert metric in done.stdout
    assert "20000 samples" in done.stdout and str(files[0].name) in done.stdout


def test_no_ppc_and_overrides(tmp_path, cli_env):
    target = tmp_path / "abl.rrd"
    done = heli(
        "run",
        "--no-ppc",
        "--duration",
        "2",
        "--rate",
        "500",
        "--x0",
        "0.1,-0.2,0,0",
        "--seed",
        "3",
        "--record",
        str(target),
        "--json",
        cwd=tmp_path,
        env=cli_env,
    )
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert data["variant"] == "no_ppc" and data["samples"] == 1000 and target.exists()


BAD_TOML = {
    "malformed": ("[run\nduration_s = 3", "not valid TOML"),
    "unknown key": ("[run]\nduraton_s = 3\n", "unknown key 'run.duraton_s'"),
    "nan mass": ("[plant.params]\nm = nan\n", "'plant.params.m'"),
    "negative mass": ("[plant.params]\nm = -1.0\n", "'plant.params.m'"),
    "unknown section": ("[plnt]\nkind = 'sim'\n", "unknown key 'plnt'"),
    "bad policy": ("[controller]\nfunnel_policy = 'hope'\n", "'controller.funnel_policy'"),
    "unknown plant in file": ("[plant]\nkind = 'moon'\n", "'plant.kind'"),
    "zero scale": ("[plant.scale]\nm = 0.0\n", "'plant.scale.m'"),
    "unknown scale": ("[plant.scale]\nmass = 1.2\n", "unknown key 'plant.scale.mass'"),
}


@pytest.mark.parametrize("case", sorted(BAD_TOML))
def test_bad_config_files(case, tmp_path, cli_env):
    text, needle = BAD_TOML[case]
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    done = heli("run", "--config", str(cfg), cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, needle)
    assert done.returncode == 2
    assert not (tmp_path / "recordings").exists() or not any((tmp_path / "recordings").iterdir())


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--plant", "moon"], "unknown plant 'moon'"),
        (["--x0", "0.1,0.2"], "--x0 needs 4"),
        (["--x0", "a,b,c,d"], "--x0 needs numbers"),
        (["--x0", "nan,0,0,0"], "finite"),
        (["--x0", "-1.2,0,0,0"], "outside the envelope"),
        (
            ["--x0", "-0.8,0,0,0", "--set", "plant.realism.mechanical_stop=true"],
            "below the mechanical stop",
        ),
        (  # refused as the service refuses it (the CLI did not check the reference)
            ["--set", "reference.kind=hold", "--set", "reference.pitch_offset=0.85"],
            "reference reaches pitch 0.850 rad; the limit is 0.785 rad",
        ),
        (["--duration", "-3"], "'run.duration_s'"),
        (["--rate", "0"], "'run.rate_hz'"),
        (["--config", "/nonexistent/x.toml"], "does not exist"),
        (["--set", "controller.k1=[1]"], "'controller.k1'"),
        (["--set", "nonsense"], "--set needs key=value"),
        (["--duration", "abc"], "duration"),
        (["--frobnicate"], "frobnicate"),
    ],
)
def test_bad_options(args, needle, tmp_path, cli_env):
    done = heli("run", *args, cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, needle)


def test_recording_into_a_missing_folder(tmp_path, cli_env):
    done = heli("run", "--record", str(tmp_path / "nope" / "x.rrd"), cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, "does not exist")
    assert not (tmp_path / "nope").exists()


def test_recording_into_a_read_only_folder(read_only_folder, tmp_path, cli_env):
    done = heli("run", "--record", str(read_only_folder / "x.rrd"), cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, "not writable")
    assert list(read_only_folder.iterdir()) == []


def test_existing_recording_is_not_overwritten(tmp_path, cli_env):
    target = tmp_path / "keep.rrd"
    target.write_bytes(b"precious")
    done = heli("run", "--record", str(target), cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, "already exists")
    assert target.read_bytes() == b"precious"


def test_sigterm_stops_cleanly_with_a_complete_recording(tmp_path, cli_env):
    import signal
    import time

    from heli_service.record.readback import read_run

    target = tmp_path / "term.rrd"
    proc = subprocess.Popen(
        # The miss budget is not under test here; a shared machine may miss deadlines.
        [
            heli_exe(),
            "run",
            "--realtime",
            "--duration",
            "30",
            "--record",
            str(target),
            "--set",
            "safety.deadline_miss_budget=1000000",
        ],
        cwd=tmp_path,
        env=cli_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # SIGTERM once the run is under way: its recording has grown by flushed samples (a second
    # of run is ~0.4 MB) past what it holds from the start (properties, the blueprint); a fixed
    # sleep fell in the start-up on a loaded machine
    partial = target.with_name(target.name + ".partial")
    deadline = time.monotonic() + 60
    first = None
    while time.monotonic() < deadline and proc.poll() is None:
        size = partial.stat().st_size if partial.exists() else 0
        if size and first is None:
            first = size
        if first is not None and size > first + 400_000:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    run = read_run(target)
    assert run.result.status == "stopped", run.result
    assert 500 < len(run.samples) < 30_000
    recorded = [COLUMN[name] for name in law_signals("ppc")]  # not the baselines' integrators
    assert np.isfinite(run.samples[-1, recorded]).all()  # the last row was written whole
    assert np.isnan(run.samples[:, COLUMN["integral_pitch"]]).all()  # the seed has none


def test_heli_laws_lists_every_law_with_its_parameters(tmp_path, cli_env):
    """`heli laws`: every law by name with one line and its parameters (key, default, the
    meaning with its units, as its dataclass documents it); `heli laws NAME` its whole doc;
    an unknown name is one line naming the known ones."""
    listing = heli("laws", cwd=tmp_path, env={**cli_env, "COLUMNS": "200"})
    assert listing.returncode == 0, listing.stderr
    for name in ("ppc", "no_ppc", "classic_ppc", "lqr_i", "pid"):
        assert f"\n{name}: " in f"\n{listing.stdout}"
    assert "controller.classic.rho0" in listing.stdout and "controller.pid.kp" in listing.stdout
    assert "DSC filter time constant [s]" in listing.stdout  # units are not eaten as markup
    one = heli("laws", "lqr_i", cwd=tmp_path, env={**cli_env, "COLUMNS": "200"})
    assert one.returncode == 0 and "setup_lab_heli_2d.m" in one.stdout
    assert "controller.lqr_i.q" in one.stdout and "[1/rad²]" in one.stdout
    assert "controller.k1" not in one.stdout  # the seed's parameters are not lqr_i's
    assert_one_line_error(heli("laws", "lqx", cwd=tmp_path, env=cli_env), "no law named 'lqx'")


def test_version_and_bare_invocation(tmp_path, cli_env):
    from heli_service import __version__

    done = heli("--version", cwd=tmp_path, env=cli_env)
    assert done.returncode == 0 and done.stdout.strip() == f"heli_service {__version__}"
    done = heli(cwd=tmp_path, env=cli_env)
    assert done.returncode == 0 and "Commands" in done.stdout and done.stderr == ""
    done = heli("launch", cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, "No such command 'launch'")


def test_help_keeps_the_units(tmp_path, cli_env):
    """Units in brackets are text, not markup the help renderer may swallow."""
    done = heli("run", "--help", cwd=tmp_path, env=cli_env)
    assert done.returncode == 0
    text = " ".join(done.stdout.split())
    assert "Run length [s]" in text and "Control rate [Hz]" in text and "[rad, rad/s]" in text
    done = heli("--help", cwd=tmp_path, env=cli_env)
    assert done.returncode == 0 and all(
        name in done.stdout for name in ("run", "compare", "serve", "router", "rigs", "cmd", "view")
    )


def test_a_run_that_raises_is_failed_in_exit_code_status_and_recording(tmp_path, cli_env):
    target = tmp_path / "x.rrd"
    done = heli(
        "run",
        "--duration",
        "2",
        "--record",
        str(target),
        "--set",
        'reference.kind="steps"',
        "--set",
        "reference.transition_s=1e-300",  # the smoothstep divides by it: ZeroDivisionError
        cwd=tmp_path,
        env=cli_env,
    )
    assert done.returncode == 1  # a run that failed, not bad input
    assert_one_line_error(done, "run ended: failed: ZeroDivisionError")
    from heli_service.record.readback import read_run

    assert not target.exists()  # a run that failed is named so: x.failed.rrd
    run = read_run(tmp_path / "x.failed.rrd")
    assert run.result.status == "failed"
    assert "ZeroDivisionError" in run.result.reason
    report = heli("report", str(tmp_path / "x.failed.rrd"), cwd=tmp_path, env=cli_env)
    assert report.returncode == 0 and "failed" in report.stdout


def test_classic_ppc_from_a_far_start_is_infeasible_with_one_line(tmp_path, cli_env):
    from heli_service.record.readback import read_runs

    target = tmp_path / "far.rrd"
    done = heli(
        "run",
        "--variant",
        "classic_ppc",
        "--x0",
        "-0.7,3,0,0",
        "--record",
        str(target),
        cwd=tmp_path,
        env=cli_env,
    )
    assert done.returncode == 1  # an outcome of the run, not bad input
    assert_one_line_error(
        done,
        "error: classic_ppc cannot start: |e(0)| on pitch is 0.700 rad and on yaw is 3.000 rad "
        "≥ rho0 = 0.500 rad (controller.classic.rho0)",
    )
    assert not target.exists()  # no recording claims a run that went well
    (run,) = read_runs(tmp_path / "far.infeasible.rrd")
    assert run.result.status == "infeasible" and len(run.samples) == 0
    assert run.config.run.variant == "classic_ppc"


def test_variant_option_and_its_aliases(tmp_path, cli_env):
    done = heli(
        "run",
        "--variant",
        "classic_ppc",
        "--duration",
        "1",
        "--no-record",
        "--json",
        cwd=tmp_path,
        env=cli_env,
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["variant"] == "classic_ppc"
    same = heli(
        "run",
        "--variant",
        "no_ppc",
        "--no-ppc",
        "--duration",
        "0.1",
        "--no-record",
        "--json",
        cwd=tmp_path,
        env=cli_env,
    )
    assert same.returncode == 0 and json.loads(same.stdout)["variant"] == "no_ppc"


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--variant", "classic_ppc", "--ppc"], "--ppc contradicts --variant classic_ppc"),
        (["--no-ppc", "--variant", "ppc"], "--no-ppc contradicts --variant ppc"),
        (["--variant", "semi"], "no law named 'semi'"),
        (["--set", "run.global_ppc=false"], "unknown key 'run.global_ppc'"),
        (["--set", "controller.u_max=[30,30]"], "controller.u_max on pitch is 30 V, above"),
        (
            ["--set", "plant.limits.yaw_v=[-15,15]", "--set", "controller.u_max=[24,24]"],
            "controller.u_max on yaw is 24 V, above the plant's limit of ±15 V",
        ),
    ],
)
def test_bad_variant_and_u_max_options(args, needle, tmp_path, cli_env):
    done = heli("run", *args, cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, needle)
    assert done.returncode == 2
    assert not (tmp_path / "recordings").exists() or not any((tmp_path / "recordings").iterdir())


@pytest.mark.parametrize(
    "argv, not_loaded",
    [
        (["--help"], ("rerun", "numba", "scipy", "matplotlib", "zenoh", "dask")),
        (["run", "--duration", "1", "--no-record"], ("rerun", "matplotlib", "zenoh", "dask")),
        (["cmd", "status", "--timeout", "0.1"], ("rerun", "numba", "matplotlib", "dask")),
        # the recording is written by the recorder's own process: rerun loads there, not here
        (
            ["run", "--realtime", "--duration", "0.3", "--record", "x.rrd"],
            ("rerun", "matplotlib", "zenoh", "dask"),
        ),
    ],
    ids=["help", "run-no-record", "cmd", "realtime-recorded"],
)
def test_a_command_loads_only_the_libraries_it_uses(argv, not_loaded, tmp_path):
    """Start-up stays short: rerun (~0.35 s), numba (~0.25 s + ~0.5 s at its first dispatch)
    and the rest load where a command uses them, not with the CLI (bench_startup.py)."""
    loaded = _loaded(argv, tmp_path)
    assert "typer" in loaded  # the probe saw the CLI run
    assert loaded.isdisjoint(not_loaded), sorted(loaded & set(not_loaded))
    if "--record" in argv:  # and the recording was really written, by the child
        assert read_run(tmp_path / "x.rrd").samples.shape[0] == 300


def test_reading_a_recording_back_loads_no_compiled_law(tmp_path, cli_env):
    """A report (or comparison) of recordings derives the original funnels from the config in
    closed form: numba and the law's kernels stay unloaded (~0.5 s; it loaded them for the
    conventional funnel's default ρ∞)."""
    done = heli("run", "--variant", "classic_ppc", "--duration", "0.5", "--record", "x.rrd",
                cwd=tmp_path, env=cli_env)  # fmt: skip
    assert done.returncode == 0, done.stderr
    loaded = _loaded(["report", "x.rrd"], tmp_path)
    assert "rerun" in loaded  # the probe saw the recording read
    assert loaded.isdisjoint({"numba", "zenoh", "dask"}), sorted(loaded & {"numba", "zenoh"})


def _loaded(argv: list[str], cwd: Path) -> set[str]:
    """The top-level modules a ``heli`` command has loaded when it ends."""
    probe = (
        "import runpy, sys\n"
        "sys.argv = ['heli', *sys.argv[1:]]\n"
        "try:\n"
        "    runpy.run_module('heli_service.cli.app', run_name='__main__')\n"
        "except SystemExit:\n"
        "    pass\n"
        "print('LOADED', *sorted(m for m in sys.modules if '.' not in m), file=sys.stderr)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe, *argv], capture_output=True, text=True, timeout=120,
        cwd=cwd,
    )  # fmt: skip
    lines = [line for line in done.stderr.splitlines() if line.startswith("LOADED")]
    assert lines, done.stderr
    return set(lines[-1].split()[1:])
