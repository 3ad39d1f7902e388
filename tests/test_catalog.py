"""The run catalog (issue 27.1): ``heli ls`` lists runs from their recordings' properties
(never their rows), cached beside them; tags and notes live in a file of their own (the
recordings are not rewritten); ``heli rm`` and ``heli prune`` never remove a run in progress
nor a comparison's other runs."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest
from conftest import assert_one_line_error, heli

from heli_service.record import catalog, readback


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A recordings folder: a ppc run, an lqr_i run, a comparison of two runs, a recording
    still being written (a .partial) and a file that is not a recording."""
    root = tmp_path_factory.mktemp("lab")
    folder = root / "recordings"
    env = dict(os.environ)
    for args in (
        ["run", "--duration", "1"],
        ["run", "--variant", "lqr_i", "--duration", "0.5"],
        ["compare", "--variants", "ppc,pid", "--duration", "0.5"],
    ):
        done = heli(*args, cwd=root, env=env)
        assert done.returncode == 0, done.stderr
    first = sorted(folder.glob("*-ppc-*.rrd"))[0]
    shutil.copy(first, folder / "20261222T000000Z-ppc-inprog.rrd.partial")
    (folder / "junk.rrd").write_bytes(b"not a recording")
    return root, env


def _ls(root: Path, env: dict, *args: str) -> list[dict]:
    done = heli("ls", *args, "--json", cwd=root, env=env)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_ls_lists_every_run_newest_first_and_filters(lab):
    root, env = lab
    done = heli("ls", cwd=root, env=env)
    assert done.returncode == 0, done.stderr
    assert "junk.rrd" in done.stderr and "warning:" in done.stderr  # said, not fatal
    assert done.stdout.strip().endswith("5 of 5 runs")
    runs = _ls(root, env)
    assert [r["started_utc"] for r in runs] == sorted(
        (r["started_utc"] for r in runs), reverse=True
    )
    by_law = {r["label"]: r for r in runs if not r["in_progress"]}
    assert set(by_law) == {"ppc", "lqr_i", "pid"} or len(by_law) == 4
    lqr = next(r for r in runs if r["variant"] == "lqr_i")
    assert lqr["status"] == "completed" and lqr["samples"] == 500 and lqr["duration_s"] == 0.5
    assert lqr["settled_pitch_rad"] is None  # 0.5 s: nothing after run.settle_s = 2 s
    compared = [r for r in runs if "compare" in r["path"]]
    assert sorted(r["label"] for r in compared) == ["pid", "ppc"]
    assert len({r["path"] for r in compared}) == 1 and compared[0]["size_bytes"] > 0
    assert [r["in_progress"] for r in runs].count(True) == 1
    assert [r["variant"] for r in _ls(root, env, "--variant", "lqr_i")] == ["lqr_i"]
    assert len(_ls(root, env, "--since", "1h")) == 5
    assert _ls(root, env, "--since", "2099-01-01") == []
    assert len(_ls(root, env, "--plant", "sim", "--status", "completed")) == 5
    assert_one_line_error(heli("ls", "--since", "lately", cwd=root, env=env), "--since 'lately'")
    assert_one_line_error(heli("ls", "nowhere", cwd=root, env=env), "nowhere does not exist")


def test_the_catalog_reads_properties_never_rows_and_caches_them(lab, monkeypatch):
    """Listing assembles no sample table; a second listing reads no recording at all; a
    changed recording is read again."""
    root, _ = lab
    folder = root / "recordings"
    (folder / catalog.INDEX_FILE).unlink(missing_ok=True)

    def no_rows(*args, **kwargs):
        raise AssertionError("a catalog read replayed a recording's rows")

    monkeypatch.setattr(readback, "_assemble", no_rows)
    found, unreadable = catalog.entries([folder])
    assert len(found) == 5 and len(unreadable) == 1
    assert (folder / catalog.INDEX_FILE).exists()

    def no_reads(path):
        raise AssertionError(f"{path} was read again")

    monkeypatch.setattr(catalog, "_read_entries", no_reads)
    again, _ = catalog.entries([folder])
    assert again == found
    touched = Path(found[-1].path)
    os.utime(touched, ns=(touched.stat().st_atime_ns, touched.stat().st_mtime_ns + 1))
    with pytest.raises(AssertionError, match="read again"):
        catalog.entries([folder])


def test_tags_and_notes_are_kept_beside_the_recordings_which_stay_as_written(lab):
    root, env = lab
    run = next(r for r in _ls(root, env) if r["variant"] == "lqr_i")
    path = Path(root / run["path"]) if not Path(run["path"]).is_absolute() else Path(run["path"])
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    done = heli("tag", run["run_id"][:24], "baseline", "motor-b", cwd=root, env=env)
    assert done.returncode == 0, done.stderr
    done = heli("note", run["run_id"], "yaw belt loose", cwd=root, env=env)
    assert done.returncode == 0, done.stderr
    tagged = _ls(root, env, "--tag", "baseline")
    assert [r["run_id"] for r in tagged] == [run["run_id"]]
    assert tagged[0]["tags"] == ["baseline", "motor-b"] and tagged[0]["note"] == "yaw belt loose"
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    notes = json.loads((root / "recordings" / catalog.NOTES_FILE).read_text())
    assert notes[run["run_id"]]["tags"] == ["baseline", "motor-b"]
    assert_one_line_error(heli("tag", "2026", "x", cwd=root, env=env), "names", "runs")
    assert_one_line_error(heli("tag", "nope", "x", cwd=root, env=env), "no run 'nope'")
    assert_one_line_error(heli("tag", run["run_id"], "two words", cwd=root, env=env), "one word")


def test_rm_and_prune_dry_run_first_never_a_run_in_progress_nor_half_a_comparison(lab, tmp_path):
    source, env = lab
    root = tmp_path / "copy"
    shutil.copytree(source, root)
    folder = root / "recordings"
    lqr = next(r for r in _ls(root, env) if r["variant"] == "lqr_i")
    done = heli("prune", "--variant", "lqr_i", "--dry-run", cwd=root, env=env)
    assert done.returncode == 0 and "would remove" in done.stdout, done.stderr
    assert Path(root / lqr["path"]).exists()
    done = heli("prune", "--variant", "lqr_i", cwd=root, env=env)
    assert done.returncode == 0 and "removed" in done.stdout
    assert not (root / lqr["path"]).exists()
    done = heli("prune", "--variant", "pid", cwd=root, env=env)  # half of the comparison
    assert "a comparison that also holds runs not chosen" in done.stderr
    assert len(list(folder.glob("*compare*.rrd"))) == 1
    done = heli("prune", "--status", "completed", cwd=root, env=env)
    assert "a run in progress" in done.stderr
    assert list(folder.glob("*.partial")) and not list(folder.glob("*-ppc-*.rrd"))
    assert [r["in_progress"] for r in _ls(root, env)] == [True]
    assert_one_line_error(heli("prune", cwd=root, env=env), "needs a filter")


def test_a_report_of_many_runs_is_a_row_per_run_and_names_what_differs(tmp_path):
    """Issue 27.1: beyond four runs, ``heli report`` prints a row per run (its columns do not
    grow with the runs) and its conditions warning names the keys, not every run's value."""
    env = {**os.environ, "COLUMNS": "150"}
    for i in range(6):
        done = heli(
            "run", "--duration", "0.3", "--x0", f"0.1,0.{i + 1},0,0", "--record", f"r{i}.rrd",
            cwd=tmp_path, env=env,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
    done = heli("report", *[f"r{i}.rrd" for i in range(6)], cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr
    rows = [line for line in done.stdout.splitlines() if line.startswith("│")]
    assert len(rows) == 6 and all("completed" in row for row in rows), done.stdout
    header = next(line for line in done.stdout.splitlines() if line.startswith("┃"))
    assert header.count("┃") == 12  # run, ended, outcome, 4 metrics per axis: not per run
    (warning,) = [line for line in done.stderr.splitlines() if line.strip()]
    assert "the 6 runs were not made under the same conditions: they differ in run.x0" in warning
    assert "ppc-" not in warning and len(warning) < 200
