"""Laws from other packages (heli_service.plugin): the README's tutorial done as it says, from
a package it pip-installs; a law edited between two runs is never answered from the old
compiled loop; a plain-Python law runs in real time and a sweep says what it costs; the
service starts only the plug-ins its config allows; a bad plug-in is one line.

Each command runs the real CLI in its own process. The tutorial's package is installed with
``pip install --target`` into a folder on PYTHONPATH rather than into the project's venv (as
the tutorial says): the same package, entry point and import, without leaving a law installed
for every other test.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import RELAXED, ROOT, assert_one_line_error, heli, serving

from heli_service.record.readback import read_run
from heli_service.schema import COLUMN

README = (ROOT / "README.md").read_text()
SECTION = README[README.index("## Your own law") :]
SECTION = SECTION[: SECTION.index("\n## ", 3)]


def tutorial_files() -> dict[str, str]:
    """The files the tutorial writes: each fenced block after a line `` `path`: ``."""
    found = re.findall(r"^`(heli-smc/[^`]+)`:\n\n```\w*\n(.*?)^```", SECTION, re.M | re.S)
    return dict(found)


def tutorial_commands() -> list[list[str]]:
    """The tutorial's commands after the install, each as argv (comments dropped)."""
    block = re.search(r"Install it into.*?```sh\n(.*?)```", SECTION, re.S)
    assert block is not None
    lines = [line.split("  #")[0].strip() for line in block.group(1).splitlines()]
    commands = [shlex.split(line) for line in lines if line]
    assert commands[0][:2] == [".venv/bin/pip", "install"], commands[0]
    return commands[1:]


@pytest.fixture(scope="module")
def smc(tmp_path_factory, cli_env_module):
    """The tutorial's package, written from the README and pip-installed: (a working folder
    like a checkout's, with tests/data, and the environment that sees the package)."""
    root = tmp_path_factory.mktemp("tutorial")
    files = tutorial_files()
    assert set(files) == {"heli-smc/pyproject.toml", "heli-smc/src/heli_smc/__init__.py"}
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    site = root / "site"
    done = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site)]
        + [str(root / "heli-smc")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    work = root / "work"
    (work / "tests" / "data").mkdir(parents=True)
    shutil.copy(ROOT / "tests" / "data" / "mismatch.toml", work / "tests" / "data")
    env = {**cli_env_module, "PYTHONPATH": str(site)}
    return work, env


@pytest.fixture(scope="module")
def cli_env_module():
    import os

    env = dict(os.environ)
    env.pop("HELI_DEBUG", None)
    env["COLUMNS"] = "200"
    return env


def test_the_tutorial_s_law_installs_and_runs_as_the_readme_says(smc):
    """Every command of the tutorial, in its order: the law's doc and parameters; a run that
    tracks the paper's reference (the law is model-based: within 1e-3 rad at the end); a
    comparison beside ppc and lqr_i; a sweep of the three on the mismatched plant."""
    work, env = smc
    laws, run, compare, sweep = tutorial_commands()
    done = heli(*laws[1:], cwd=work, env=env)
    assert done.returncode == 0, done.stderr
    assert "smc: a sliding-mode law with a boundary layer" in done.stdout
    assert "controller.law.gain" in done.stdout and "[rad/s²]" in done.stdout
    assert "sliding surface is s = ė + λ e" in done.stdout  # the module's doc

    done = heli(*run[1:], cwd=work, env=env)
    assert done.returncode == 0, done.stderr
    recording = re.search(r"recordings/\S+\.rrd", done.stdout + done.stderr)
    assert recording is not None, done.stdout
    recorded = read_run(work / recording.group(0))
    assert recorded.result is not None and recorded.result.status == "completed"
    assert recorded.properties["variant"] == "smc" and recorded.config.run.variant == "smc"
    metrics = recorded.metrics
    assert metrics["pitch"]["max_abs_e_final"] < 1e-3 and metrics["yaw"]["max_abs_e_final"] < 1e-3
    assert "time_in_bound" not in metrics["pitch"]  # no funnel, no funnel metrics
    assert recorded.config.controller.law == {"gain": [10, 10]}
    e = recorded.samples[:, COLUMN["e_pitch"]]
    assert np.isfinite(e).all() and abs(e[0]) == pytest.approx(0.2)

    done = heli(*compare[1:], cwd=work, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "smc tracked" in done.stdout and "ppc tracked" in done.stdout

    done = heli(*sweep[1:], cwd=work, env=env, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "plain Python" not in done.stdout + done.stderr  # a numba law is compiled
    rows = pq.read_table(work / "sweeps" / "smc" / "results.parquet").to_pylist()
    ours = [row for row in rows if row["variant"] == "smc"]
    assert len(ours) == 16 and {row["variant"] for row in rows} == {"ppc", "lqr_i", "smc"}
    assert all(np.isfinite(row["pitch.max_abs_e"]) and row["samples"] > 0 for row in ours)
    # as the README says: the seed's law tracks the mismatched plant, smc's k = 8 does not
    assert all(row["outcome"] == "tracked" for row in rows if row["variant"] == "ppc")
    assert {row["status"] for row in ours} == {"tripped"}


LAW = '''"""A PD law for the edit test."""
# {nonce}: this test's own source, never compiled by an earlier session
import numba
from heli_service.plugin import PluginLaw


@numba.njit
def step(p, state, t, pitch, yaw, pitch_rate, yaw_rate, rp, ry, rpr, ryr, rpa, rya):
    return {scale} * (12.0 - 40.0 * (pitch - rp)), {scale} * (-20.0 * (yaw - ry))


PD = PluginLaw(name="edited_pd", doc="a PD law", step=step)
'''

FIRST_V = (
    "from heli_service import config\n"
    "from heli_service.run.loop import simulate\n"
    "cfg = config.load(None, {'run.variant': 'edited_pd', 'run.law_from': 'edited_law:PD',"
    " 'run.duration_s': 0.01})\n"
    "print(simulate(cfg).samples[0, %d])\n"
)


def test_an_edited_law_is_never_answered_from_the_old_compiled_loop(tmp_path, cli_env):
    """numba's cache notices an edit only in the cached function's own file: a loop that
    calls a law kept the old law's code after an edit of the law's module (measured, notes).
    Here the law is edited to return half its voltage between two runs in new processes:
    the second gives exactly half, and compiled afresh; the same law run again loads its
    loop from the cache (no compile notice)."""
    nonce = uuid.uuid4().hex
    (tmp_path / "edited_law.py").write_text(LAW.format(scale="1.0", nonce=nonce))
    env = {**cli_env, "PYTHONPATH": str(tmp_path)}
    script = FIRST_V % COLUMN["v_pitch"]

    def first_v() -> tuple[float, bool]:
        done = subprocess.run(
            [sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr
        return float(done.stdout.split()[-1]), "compiling the control law" in done.stderr

    v, _ = first_v()
    assert v == pytest.approx(12.0 - 40.0 * 0.2)  # x0 pitch 0.2, the sine at 0
    again, compiled = first_v()
    assert again == v and not compiled  # the same law: loaded from the cache
    (tmp_path / "edited_law.py").write_text(LAW.format(scale="0.5", nonce=nonce))
    edited, compiled = first_v()
    assert edited == pytest.approx(0.5 * v, abs=1e-12) and compiled


PLAIN = '''"""A PD law in plain Python."""
from heli_service.plugin import PluginLaw


def step(p, state, t, pitch, yaw, pitch_rate, yaw_rate, rp, ry, rpr, ryr, rpa, rya):
    state[0] += 1.0  # its own state: the samples it has seen
    return 12.0 - 40.0 * (pitch - rp) - 8.0 * (pitch_rate - rpr), -20.0 * (yaw - ry)


PD = PluginLaw(name="plain_pd", doc="a PD law in plain Python", step=step, state_size=1)
'''


def test_a_plain_python_law_runs_in_real_time_and_a_sweep_says_its_cost(tmp_path, cli_env):
    """numba cannot call a Python step: the law's loop runs as Python. It keeps 1 kHz in
    real time (a few µs per sample here), and a sweep says once that the law is uncompiled,
    with its cost per sample beside the seed's."""
    (tmp_path / "plain_law.py").write_text(PLAIN)
    env = {**cli_env, "PYTHONPATH": str(tmp_path)}
    done = heli(
        "run", "--law", "plain_law:PD", "--realtime", "--duration", "1", "--json",
        cwd=tmp_path, env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["status"] == "completed" and result["samples"] == 1000
    assert result["variant"] == "plain_pd"
    done = heli(
        "sweep", "--out", "sw", "--law", "plain_law:PD", "--vary", "x0.pitch=-0.3,0.3",
        "--duration", "1", cwd=tmp_path, env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    said = [line for line in done.stderr.splitlines() if "plain Python" in line]
    assert len(said) == 1 and "µs per sample here" in said[0], done.stderr
    rows = pq.read_table(tmp_path / "sw" / "results.parquet").to_pylist()
    assert sorted({row["variant"] for row in rows}) == ["plain_pd", "ppc"]


def _cmd(endpoint: str, *args: str, cwd: Path, env: dict) -> subprocess.CompletedProcess:
    return heli("cmd", *args, "--connect", endpoint, cwd=cwd, env=env, timeout=60)


def test_the_service_starts_an_installed_plug_in_only_when_its_config_allows_it(smc, tmp_path):
    """``[service] laws`` with smc: an operator's start of smc runs and completes; the default
    (built-in laws only) refuses it with one line, before anything is loaded for it."""
    work, env = smc
    allowing = tmp_path / "allowing.toml"
    allowing.write_text(RELAXED.read_text() + '\n[service]\nlaws = ["ppc", "smc"]\n')
    with serving(tmp_path / "a", config_file=allowing, env=env) as (_, _, endpoint):
        done = _cmd(endpoint, "start", "--variant", "smc", "--duration", "0.5", cwd=work, env=env)
        assert done.returncode == 0, done.stderr
        started = json.loads(done.stdout)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            status = json.loads(_cmd(endpoint, "status", cwd=work, env=env).stdout)
            if status["state"] == "idle" and status.get("last_run"):
                break
            time.sleep(0.2)
        assert status["last_run"]["run_id"] == started["started"]
        assert status["last_run"]["status"] == "completed"
        recorded = read_run(Path(started["recording"]))
        assert recorded.config.run.variant == "smc" and len(recorded.samples) == 500
    with serving(tmp_path / "b", env=env) as (_, _, endpoint):
        done = _cmd(endpoint, "start", "--variant", "smc", "--duration", "0.5", cwd=work, env=env)
        assert_one_line_error(done, "law 'smc' is not allowed on this service")
        body = json.dumps({"overrides": {"run": {"law_from": "os:system"}}})
        done = _cmd(endpoint, "start", "--body", body, cwd=work, env=env)
        assert_one_line_error(done, "'run.law_from' may not be set by a remote start")


CHECKED = r'''"""A PD law that starts only near its reference."""
from heli_service.plugin import PluginLaw


def step(p, state, t, pitch, yaw, pitch_rate, yaw_rate, rp, ry, rpr, ryr, rpa, rya):
    return 12.0 - 40.0 * (pitch - rp) - 8.0 * (pitch_rate - rpr), -20.0 * (yaw - ry)


def near(params, pitch, yaw, ref_pitch, ref_yaw):
    if abs(yaw - ref_yaw) > 1.0:
        return f"|e_yaw(0)| = {abs(yaw - ref_yaw):.2f} rad > 1 rad\n(it needs a near start)"
    return None


def broken(params, pitch, yaw, ref_pitch, ref_yaw):
    return 1 / 0


PD = PluginLaw(name="near_pd", doc="a PD law with a start check", step=step, start_check=near)
BROKEN = PluginLaw(name="broken_pd", doc="its check raises", step=step, start_check=broken)
'''


def test_a_plug_in_s_start_check_refuses_before_any_voltage(tmp_path, cli_env):
    """A plug-in's start check sees the first measurement and reference: a far start ends
    ``infeasible`` with its reason in one line and no sample (no voltage), a near one runs; in
    a sweep the far scenario is an infeasible row beside tracked ones; a check that raises
    fails the run naming the law, before any voltage."""
    from heli_service.record.readback import read_runs

    (tmp_path / "checked_law.py").write_text(CHECKED)
    env = {**cli_env, "PYTHONPATH": str(tmp_path)}

    def run(*args: str) -> subprocess.CompletedProcess:
        return heli("run", "--duration", "1", *args, cwd=tmp_path, env=env)

    far = run("--law", "checked_law:PD", "--x0", "0,2,0,0", "--record", "far.rrd")
    assert far.returncode == 1
    assert_one_line_error(
        far, "error: near_pd cannot start: |e_yaw(0)| = 2.00 rad > 1 rad (it needs a near start)"
    )
    (recorded,) = read_runs(tmp_path / "far.infeasible.rrd")
    assert recorded.result.status == "infeasible" and len(recorded.samples) == 0
    near = run("--law", "checked_law:PD", "--x0", "0,0.5,0,0", "--no-record", "--json")
    assert near.returncode == 0, near.stderr
    assert json.loads(near.stdout)["status"] == "completed"
    done = heli(
        "sweep", "--out", "sw", "--law", "checked_law:PD", "--variants", "near_pd",
        "--vary", "x0.yaw=0.5,2", "--duration", "1", cwd=tmp_path, env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = pq.read_table(tmp_path / "sw" / "results.parquet").to_pylist()
    outcomes = {row["x0.yaw"]: (row["outcome"], row["samples"]) for row in rows}
    assert outcomes[2.0] == ("infeasible", 0) and outcomes[0.5][1] == 1000
    broken = run("--law", "checked_law:BROKEN", "--record", "broken.rrd")
    assert broken.returncode == 1
    assert_one_line_error(
        broken, "law 'broken_pd': its start_check raised ZeroDivisionError: division by zero"
    )
    (recorded,) = read_runs(tmp_path / "broken.failed.rrd")
    assert recorded.result.status == "failed" and len(recorded.samples) == 0


OWN = r'''"""A PD law on sliding surfaces, which it records as its own signals."""
import numba

from heli_service.plugin import PluginLaw


@numba.njit
def step(p, state, t, pitch, yaw, pitch_rate, yaw_rate, rp, ry, rpr, ryr, rpa, rya):
    state[0] = pitch_rate + 5.0 * (pitch - rp)  # its surfaces: its own signals, every sample
    state[1] = yaw_rate + 5.0 * (yaw - ry)
    state[2] += 1.0  # its state beyond its signals: not recorded
    return 12.0 - 8.0 * state[0], -4.0 * state[1]


SURFACES = PluginLaw(
    name="surface_pd",
    doc="a PD law on sliding surfaces",
    step=step,
    state_size=3,
    signals=(("s_pitch", "rad/s"), ("s_yaw", "rad/s")),
)
TOO_MANY = PluginLaw(
    name="too_many", doc="more signals than state", step=step, state_size=1,
    signals=(("a", "1"), ("b", "1")),
)  # fmt: skip
'''


def test_a_plug_in_s_own_signals_are_recorded_exported_and_drawn(tmp_path, cli_env):
    """A plug-in's ``signals`` (its state's first floats) are in its recording under
    ``/law/signals``, by its names, offline (the compiled block loop) and in real time (the
    per-sample loop), equal to what they are computed from in the recorded e and rates; its
    export names them with their units and leaves the columns it does not use out; its
    dashboard has their panel; a law that declares more signals than its state is one line."""
    from rerun.chunk import RrdReader

    (tmp_path / "own_law.py").write_text(OWN)
    env = {**cli_env, "PYTHONPATH": str(tmp_path)}
    for how in ("offline", "realtime"):
        extra = ("--realtime",) if how == "realtime" else ()
        done = heli(
            "run", "--law", "own_law:SURFACES", "--duration", "1", *extra,
            "--record", f"{how}.rrd", cwd=tmp_path, env=env,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        run = read_run(tmp_path / f"{how}.rrd")
        assert run.own_labels == (("s_pitch", "rad/s"), ("s_yaw", "rad/s"))
        signals = run.signals
        assert len(signals["s_pitch"]) == 1000 and "law_0" not in signals
        for axis in ("pitch", "yaw"):
            expected = signals[f"{axis}_rate"] + 5.0 * signals[f"e_{axis}"]
            np.testing.assert_allclose(signals[f"s_{axis}"], expected, rtol=0, atol=1e-12)
        assert np.isnan(run.column("law_2")).all()  # its third float is state, not a signal
    paths = {str(chunk.entity_path) for chunk in RrdReader(tmp_path / "offline.rrd").stream()}
    assert "/law/signals" in paths
    done = heli("export", "offline.rrd", "--out", "o.csv", cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr
    header, units = (tmp_path / "o.csv").read_text().splitlines()[:2]
    names, unit_of = header.split(","), dict(zip(header.split(","), units.split(","), strict=True))
    assert unit_of["s_pitch"] == unit_of["s_yaw"] == "rad/s"
    assert not any(name.startswith("law_") for name in names)
    from heli_service.record.contract import recorded_entities

    panels = [entity.panel for entity in recorded_entities(run.properties)]
    assert "the law's own signals: s_pitch [rad/s], s_yaw [rad/s]" in panels
    bad = heli("run", "--law", "own_law:TOO_MANY", "--no-record", cwd=tmp_path, env=env)
    assert_one_line_error(bad, "2 signals but state_size 1")


CLASH = """from heli_service.plugin import PluginLaw


def step(*args):
    return 0.0, 0.0


PPC = PluginLaw(name="ppc", doc="a clash", step=step)
NOT_A_LAW = 3
"""


def test_a_bad_plug_in_is_one_line(tmp_path, cli_env):
    (tmp_path / "bad_laws.py").write_text(CLASH)
    env = {**cli_env, "PYTHONPATH": str(tmp_path)}

    def run(*args: str) -> subprocess.CompletedProcess:
        return heli("run", "--duration", "0.1", "--no-record", *args, cwd=tmp_path, env=env)

    assert_one_line_error(run("--law", "bad_laws:PPC"), "'ppc' is a built-in law's name")
    assert_one_line_error(run("--law", "bad_laws:NOT_A_LAW"), "is not a heli_service.plugin")
    assert_one_line_error(run("--law", "no_such_module:X"), "cannot import 'no_such_module'")
    assert_one_line_error(run("--law", "bad_laws"), "give it as module:attribute")
    (tmp_path / "typo_laws.py").write_text("def step(:\n")
    assert_one_line_error(
        run("--law", "typo_laws:X"), "importing 'typo_laws' failed: SyntaxError", "(line 1)"
    )
    assert_one_line_error(run("--variant", "nope"), "no law named 'nope'", "heli_service.laws")
    assert_one_line_error(
        run("--variant", "lqr_i", "--set", "controller.law.k=1"), "[controller.law]"
    )
