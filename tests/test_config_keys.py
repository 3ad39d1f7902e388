"""Config keys a user can discover (issue 27.2): ``heli config show`` prints the effective
config as TOML that loads back to the same config, every key with its meaning; ``heli config
keys`` lists them; a bad ``--set`` says what the key takes, with an example that works."""

from __future__ import annotations

import tomllib

from conftest import ROOT, assert_one_line_error, heli

from heli_service import config
from heli_service.config_docs import every_key


def test_every_key_has_a_meaning_and_a_form():
    """Each leaf of the config, once, documented where it is defined (a ``#:`` comment of the
    section or of the typed parameters it builds)."""
    keys = every_key()
    names = [k.key for k in keys]
    assert len(names) == len(set(names)) > 100
    assert "controller.lqr_i.q" in names and "plant.realism.noise_std_rad" in names
    assert [k.key for k in keys if not k.doc] == []
    forms = {k.key: k.form for k in keys}
    assert forms["controller.k1"] == "[pitch, yaw]"
    assert forms["plant.limits.pitch_v"] == "[min, max] (or unset)"
    assert forms["run.realtime"] == "true|false"
    assert forms["reference.kind"] == '"sine"|"steps"|"hold"'


def test_config_show_is_the_effective_config_as_toml_that_loads_back(tmp_path, cli_env):
    given = ["--config", str(ROOT / "tests" / "data" / "mismatch.toml")]
    given += ["--set", "run.duration_s=5", "--set", "controller.k1=[20,19]"]
    done = heli("config", "show", *given, cwd=tmp_path, env=cli_env)
    assert done.returncode == 0, done.stderr
    shown = tomllib.loads(done.stdout)
    expected = config.load(
        ROOT / "tests" / "data" / "mismatch.toml",
        {"run.duration_s": 5, "controller.k1": [20, 19]},
    )
    assert config.validate(shown) == expected
    line = next(x for x in done.stdout.splitlines() if x.startswith("duration_s"))
    assert "(default 20.0)" in line and "[s]" in line
    line = next(x for x in done.stdout.splitlines() if x.startswith("k1 "))
    assert "[1/s]" in line and "(default [18.0, 18.0])" in line
    assert "# plant.limits.pitch_v = [min, max] (or unset)" in done.stdout  # unset, commented


def test_config_keys_lists_a_section(tmp_path, cli_env):
    done = heli("config", "keys", "controller.lqr_i", cwd=tmp_path, env=cli_env)
    assert done.returncode == 0, done.stderr
    rows = [line.split()[0] for line in done.stdout.splitlines()[1:] if line.startswith("c")]
    assert rows[:2] == ["controller.lqr_i.q", "controller.lqr_i.r"]
    assert "[1/V²]" in done.stdout
    assert_one_line_error(
        heli("config", "keys", "nope", cwd=tmp_path, env=cli_env), "no config key starts with"
    )


def test_a_bad_set_names_the_shape_with_an_example_that_works(tmp_path, cli_env):
    def run(*args: str):
        return heli("run", "--duration", "0.2", "--no-record", *args, cwd=tmp_path, env=cli_env)

    assert_one_line_error(
        run("--set", "controller.k1=-1"),
        "controller.k1 takes [pitch, yaw], e.g. --set controller.k1=[18.0,18.0]",
    )
    assert run("--set", "controller.k1=[18.0,18.0]").returncode == 0
    assert_one_line_error(
        run("--set", "controller.k_1=3"), "did you mean controller.k1", "heli config keys"
    )
    assert_one_line_error(
        run("--set", "plant.realism.velocity=fast"),
        """e.g. --set 'plant.realism.velocity="true"'""",
    )


COMMANDS = [
    ["run"], ["compare"], ["sweep"], ["report"], ["export"], ["serve"], ["router"], ["rigs"],
    ["monitor"], ["cmd"], ["emulator"], ["view"], ["laws"], ["rig", "check"],
    ["config", "show"], ["config", "keys"],
]  # fmt: skip


def test_every_command_s_help_has_examples_and_values_as_a_user_writes_them(tmp_path, cli_env):
    """Two or three examples each; an option's value reads as one writes it (``--set
    KEY=VALUE``, ``--duration NUMBER``), never as a Python type (``<list[str]>``)."""
    for command in COMMANDS:
        done = heli(*command, "--help", cwd=tmp_path, env=cli_env)
        assert done.returncode == 0, (command, done.stderr)
        text = done.stdout
        examples = text[text.index("Examples:") :].split("\n\n")[0].splitlines()[1:]
        assert len(examples) >= 2 and all(e.strip().startswith("heli ") for e in examples), (
            command,
            examples,
        )
        options = [line for line in text.splitlines() if line.lstrip().startswith("--")]
        assert not [line for line in options if "<" in line.split("  ")[0]], (command, options)
    run_help = heli("run", "--help", cwd=tmp_path, env=cli_env).stdout
    assert "--set KEY=VALUE" in run_help and "--duration NUMBER" in run_help
