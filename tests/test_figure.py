"""The comparison figure and dashboard (``heli compare --figure/--size``), from real recordings.

What can be checked without eyes: the files are valid PNG/PDF/SVG of the paper size, the
panel letters are distinct, no text is under 8 pt, breaches of the original funnel are shaded
exactly where the samples are outside it (the funnel recomputed here from its closed form),
re-anchors are ticks where the funnel clock restarts, v is clipped with the clip stated, the
legend lies off every panel; the dashboard colours each run's funnel and chooses its ranges.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_line_error, blueprint_views, heli
from PIL import Image

from heli_service.record.compare import figure_title
from heli_service.record.contract import RUN_PALETTES
from heli_service.record.figure import FigureSize, draw_figure
from heli_service.record.readback import read_runs
from heli_service.schema import EventKind

PAPER_WIDTH_IN = 7.16  #: a two-column journal figure
HARD = (
    "--x0",
    "0.8,2,0,0",
    "--set",
    "plant.scale.m=1.15",
    "--set",
    "plant.scale.Kpp=0.85",
    "--set",
    "plant.scale.Kyy=0.85",
)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("HELI_DEBUG", None)
    return env


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """The paper scenario and the hard case, 2 s each, compared now (PNG, metrics) and again
    from their recordings (the paper's as PDF, the hard case's as SVG: ~3 s a render)."""
    folder = tmp_path_factory.mktemp("figure")
    for name, extra, suffix in (("paper", (), "pdf"), ("hard", HARD, "svg")):
        done = heli(
            "compare",
            "--duration",
            "2",
            *extra,
            "--size",
            "paper",
            "--record",
            f"{name}.rrd",
            "--figure",
            f"{name}.png",
            "--metrics",
            f"{name}.json",
            cwd=folder,
            env=_env(),
        )
        assert done.returncode == 0, done.stderr
        again = [f"{name}.rrd", "--record", f"{name}-{suffix}.rrd", "--figure", f"{name}.{suffix}"]
        done = heli("compare", *again, cwd=folder, env=_env())
        assert done.returncode == 0, done.stderr
    return folder


def _figure(folder: Path, name: str, size: FigureSize = FigureSize.PAPER):
    runs = read_runs(folder / f"{name}.rrd")
    fig = draw_figure(runs, figure_title(runs), size)
    fig.draw_without_rendering()  # lays the figure out: tick labels exist, extents are known
    return runs, fig


def _axes(fig, gid: str):
    (ax,) = [ax for ax in fig.axes if ax.get_gid() == gid]
    return ax


def _original_funnel(run, axis: str) -> np.ndarray:
    """The run's original funnel from its closed form (DESIGN §2), clock from 0: ρ(t) for
    conventional PPC (unset ρ∞, l: the global funnel's end I(k_m) and λ), else I(ω(t))."""
    law = run.config.controller
    t = run.column("time_s")
    if run.config.run.variant == "classic_ppc":
        c = law.classic
        end = np.sqrt(law.vartheta) * law.k_m / np.sqrt(1 - law.k_m**2)
        rho_inf = end if c.rho_inf is None else c.rho_inf
        decay = law.decay if c.decay is None else c.decay
        return (c.rho0 - rho_inf) * np.exp(-decay * t) + rho_inf
    omega = (1.0 - law.k_m) * np.exp(-law.decay * t) + law.k_m
    with np.errstate(divide="ignore"):
        return np.where(omega < 1.0, np.sqrt(law.vartheta) * omega / np.sqrt(1 - omega**2), np.inf)


def _outside_episodes(run, axis: str) -> list[tuple[float, float]]:
    """(first outside sample's time, first inside sample's time) of each breach episode."""
    t = run.column("time_s")
    outside = np.abs(run.column(f"e_{axis}")) >= _original_funnel(run, axis)
    episodes, start = [], None
    for k in range(len(t)):
        if outside[k] and start is None:
            start = t[k]
        if not outside[k] and start is not None:
            episodes.append((start, t[k]))
            start = None
    if start is not None:
        episodes.append((start, t[-1] + 1.0 / run.config.run.rate_hz))
    return episodes


def test_files_are_valid_png_pdf_svg_of_the_paper_width(made):
    for name in ("paper", "hard"):
        png = made / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        with Image.open(png) as image:
            width_px, _ = image.size
            dpi = image.info["dpi"][0]
        assert width_px / dpi == pytest.approx(PAPER_WIDTH_IN, abs=0.02)
    pdf = (made / "paper.pdf").read_bytes()
    assert pdf.startswith(b"%PDF-") and pdf.rstrip().endswith(b"%%EOF")
    box = re.search(rb"/MediaBox\s*\[\s*0\s+0\s+([\d.]+)\s+([\d.]+)\s*\]", pdf)
    assert box and float(box.group(1)) / 72.0 == pytest.approx(PAPER_WIDTH_IN, abs=0.01)
    svg = (made / "hard.svg").read_text()
    width = re.search(r'<svg[^>]*\swidth="([\d.]+)pt"', svg)
    assert width and float(width.group(1)) / 72.0 == pytest.approx(PAPER_WIDTH_IN, abs=0.01)
    assert "<text" in svg  # text stays text (svg.fonttype none): vector, searchable


def test_letters_distinct_text_at_least_8_pt_width_of_a_journal_figure(made):
    from matplotlib.text import Text

    for name in ("paper", "hard"):
        _, fig = _figure(made, name)
        assert fig.get_size_inches()[0] == pytest.approx(PAPER_WIDTH_IN)
        letters = [
            re.match(r"\(([a-z])\)", text.get_text()).group(1)
            for text in fig.findobj(Text)
            if text.get_gid() == "panel-letter"
        ]
        assert len(letters) == len(fig.axes) == 10 and len(set(letters)) == 10
        shown = [
            text
            for text in fig.findobj(Text)
            if text.get_visible() and text.get_text().strip() and _on_figure(fig, text)
        ]
        assert len(shown) > 60  # tick labels included
        small = [(t.get_text(), t.get_fontsize()) for t in shown if t.get_fontsize() < 8.0]
        assert not small, small


def _on_figure(fig, text) -> bool:
    """A tick label outside its axis' limits is not drawn (matplotlib keeps it hidden)."""
    box = text.get_window_extent()
    return box.width > 0 and fig.bbox.overlaps(box)


def test_breaches_of_the_original_funnel_are_shaded_where_the_samples_are_outside(made):
    for name in ("paper", "hard"):
        runs, fig = _figure(made, name)
        metrics = json.loads((made / f"{name}.json").read_text())["runs"]
        for run in runs:
            for axis in ("pitch", "yaw"):
                episodes = _outside_episodes(run, axis)
                assert len(episodes) == metrics[run.label][axis]["violations"]
                for row in ("log", "error"):
                    ax = _axes(fig, f"{row}:{axis}")
                    spans = sorted(
                        (p.get_x(), p.get_x() + p.get_width())
                        for p in ax.patches
                        if p.get_gid() == f"breach:{run.label}:{axis}"
                    )
                    np.testing.assert_allclose(spans, episodes, atol=1e-9)
    runs, _ = _figure(made, "hard")  # the hard case does breach: the test above saw spans
    assert all(_outside_episodes(run, "yaw") for run in runs)


def test_reanchors_are_ticks_where_the_funnel_clock_restarts(made):
    runs, fig = _figure(made, "hard")
    ticks = 0
    for run in runs:
        for axis in ("pitch", "yaw"):
            times = [
                e.time_s
                for e in run.events
                if e.kind is EventKind.FUNNEL
                and e.data["axis"] == axis
                and e.data["action"].startswith("reanchor")
            ]
            clock, t = run.column(f"funnel_clock_{axis}"), run.column("time_s")
            restarts = t[1:][np.diff(clock) < 0]  # the clock falls back to 0 at a re-anchor
            np.testing.assert_allclose(restarts, times, atol=1.5 / run.config.run.rate_hz)
            for row in ("log", "error"):
                ax = _axes(fig, f"{row}:{axis}")
                marks = [
                    line for line in ax.lines if line.get_gid() == f"reanchor:{run.label}:{axis}"
                ]
                if not times:
                    assert not marks
                    continue
                (mark,) = marks
                assert mark.get_linestyle() == "None" and mark.get_marker() == "^"
                np.testing.assert_allclose(mark.get_xdata(), times)
                assert list(mark.get_ydata()) == [0.0] * len(times)  # the bottom edge
                ticks += 1
    assert ticks >= 2  # the global-PPC run re-anchored its yaw funnel


def test_v_is_clipped_to_a_stated_range(made):
    clipped_somewhere = False
    for name in ("paper", "hard"):
        runs, fig = _figure(made, name)
        for axis in ("pitch", "yaw"):
            ax = _axes(fig, f"v:{axis}")
            lo, hi = ax.get_ylim()
            clip = 3.0 * 24.0  # 3 × the sim plant's ±24 V
            assert np.isfinite([lo, hi]).all() and -clip <= lo < hi <= clip
            shown = np.concatenate([r.column(f"v_{axis}")[r.column("time_s") <= 2.0] for r in runs])
            title = ax.get_title(loc="left")
            # what the panel does not show lies beyond the stated clip, never inside it
            hidden = shown[(shown < lo) | (shown > hi)]
            assert np.all(np.abs(hidden) > clip)
            if len(hidden):
                clipped_somewhere = True
                peak = max(float(np.max(np.abs(r.column(f"v_{axis}")))) for r in runs)
                assert f"clipped to ±{clip:g} V" in title, title
                assert f"max |v| = {peak:.2g} V" in title, title
                if np.any(hidden > hi):
                    assert hi == clip
                if np.any(hidden < lo):
                    assert lo == -clip
            else:
                assert "clipped" not in title
    assert clipped_somewhere  # v reaches ±1500 V in the paper run, 3.5e8 V in the hard case


def test_legend_lies_off_every_panel(made):
    for name in ("paper", "hard"):
        for size in FigureSize:
            _, fig = _figure(made, name, size)
            (legend,) = fig.legends
            box = legend.get_window_extent()
            for ax in fig.axes:
                assert not box.overlaps(ax.get_window_extent()), (name, size, ax.get_gid())
                # and its own legends, if any, are none
                assert ax.get_legend() is None


def test_title_says_reference_and_plant_mismatch(made):
    runs = read_runs(made / "hard.rrd")
    title = figure_title(runs)
    assert "sine reference" in title
    assert "plant vs model: m +15 %, Kpp -15 %, Kyy -15 %" in title
    assert "plant = model" in figure_title(read_runs(made / "paper.rrd"))


def test_title_of_realism_steps_and_differing_plants():
    from heli_service import config
    from heli_service.record.readback import RecordedRun
    from heli_service.schema import WIDTH

    def run(label, **overrides):
        return RecordedRun(
            label=label,
            samples=np.zeros((0, WIDTH)),
            events=[],
            properties={"variant": label},
            result=None,
            config=config.load(overrides=overrides),
        )

    steps = {"reference.kind": "steps", "plant.realism.quantize": True}
    title = figure_title([run("a", **steps), run("b", **steps)])
    assert "steps reference" in title and "plant = model; realism: quantize" in title
    noisy = {"plant.realism.noise_std_rad": [0.001, 0.002], "controller.model.Dp": 0.5}
    title = figure_title([run("a", **noisy), run("b", **noisy)])
    dp = 100.0 * (config.load().plant.params.Dp / 0.5 - 1.0)
    assert f"Dp {dp:+.3g} %" in title and "noise_std_rad = [0.001, 0.002]" in title
    title = figure_title([run("a"), run("b", **{"plant.scale.m": 1.1})])
    assert title.endswith("plants differ")
    title = figure_title([run("a"), run("b", **{"reference.kind": "hold"})])
    assert "references differ" in title


def test_screen_size_and_bad_suffix(made, tmp_path):
    done = heli(
        "compare",
        str(made / "hard.rrd"),
        "--size",
        "screen",
        "--record",
        "s.rrd",
        "--figure",
        "s.png",
        cwd=tmp_path,
        env=_env(),
    )
    assert done.returncode == 0, done.stderr
    with Image.open(tmp_path / "s.png") as image:
        assert image.size[0] / image.info["dpi"][0] > 10.0
    done = heli(
        "compare",
        str(made / "hard.rrd"),
        "--record",
        "b.rrd",
        "--figure",
        "f.jpg",
        cwd=tmp_path,
        env=_env(),
    )
    assert_one_line_error(done, "f.jpg", ".png, .pdf or .svg")
    assert done.returncode == 2 and not (tmp_path / "b.rrd").exists()
    done = heli("compare", str(made / "hard.rrd"), "--size", "poster", cwd=tmp_path, env=_env())
    assert done.returncode == 2 and "Traceback" not in done.stderr


def test_three_runs_each_in_its_own_colour_and_style(made):
    runs = read_runs(made / "paper.rrd")  # heli compare runs the three variants
    assert [run.label for run in runs] == ["ppc", "no_ppc", "classic_ppc"]
    fig = draw_figure(runs, None, FigureSize.PAPER)
    (legend,) = fig.legends
    handles = legend.legend_handles[: len(runs)]
    assert [h.get_label() for h in handles] == [run.label for run in runs]
    looks = [(h.get_color(), h.get_linestyle()) for h in handles]
    assert len(set(looks)) == 3
    ax = _axes(fig, "error:yaw")
    for run, look in zip(runs, looks, strict=True):  # each run's error drawn in its look
        e = run.column("e_yaw")
        assert any(
            (line.get_color(), line.get_linestyle()) == look and np.array_equal(line.get_ydata(), e)
            for line in ax.lines
        )
    labels = [text.get_text() for text in legend.get_texts()]
    assert any("classic_ppc's funnel ±ρ(t)" in label for label in labels), labels


def test_dashboard_colours_each_funnel_and_chooses_ranges(made):
    from dashboards import comparison
    from heli_service.record.figure import legend_corners, panel_ranges

    runs = read_runs(made / "hard.rrd")
    labels = [run.label for run in runs]
    views = {
        str(view.name): view
        for view in blueprint_views(comparison(labels, panel_ranges(runs), legend_corners(runs)))
    }
    for axis_index, axis in enumerate(("pitch", "yaw")):
        (view,) = [v for name, v in views.items() if f"{axis} error" in name]
        for index, label in enumerate(labels):
            override = view.visualizer_overrides[f"/runs/{label}/error/{axis}"]
            colours = set(override.colors.as_arrow_array().to_pylist())
            assert colours == {RUN_PALETTES[index][axis_index]}  # e and ±I in the run's colour
        ((lo, hi),) = view.properties["ScalarAxis"].range.as_arrow_array().to_pylist()
        peak = max(float(np.max(np.abs(run.column(f"e_{axis}")))) for run in runs)
        assert -lo >= peak and hi >= peak and hi < 2.0 * peak  # the errors choose it
        (corner,) = view.properties["PlotLegend"].corner.as_arrow_array().to_pylist()
        assert corner in (2, 4)  # RightTop, RightBottom: off the transient at the left
    (v_view,) = [v for name, v in views.items() if name.startswith("(g, h) control v")]
    ((lo, hi),) = v_view.properties["ScalarAxis"].range.as_arrow_array().to_pylist()
    assert np.isfinite([lo, hi]).all() and hi <= 72.0 + 1e-9 and lo >= -72.0 - 1e-9


def test_the_comparison_dashboard_gives_every_run_its_own_colour_on_every_panel(made):
    """Issue 27.4: on each panel, each run's measured series (not the shared reference, drawn
    once per run in its black) in colours no other run has there; ‖Ŵ‖_F included. The first
    tab holds the figure's panels, lettered as the figure's (a)-(j)."""
    import rerun.blueprint as rrb

    from dashboards import comparison
    from heli_service.record.contract import ENTITIES, REFERENCE_COLOR

    labels = ["ppc", "no_ppc", "classic_ppc", "lqr_i", "pid"]
    blueprint = comparison(labels)
    views = blueprint_views(blueprint)
    checked = 0
    for view in views:
        if not isinstance(view, rrb.TimeSeriesView):
            continue
        per_run = {}
        for path, override in view.visualizer_overrides.items():
            label, sub = path.removeprefix("/runs/").split("/", 1)
            colours = set(override.colors.as_arrow_array().to_pylist()) - {REFERENCE_COLOR}
            per_run[label] = colours
            assert sub in ENTITIES
        assert set(per_run) == set(labels), view.name  # every run, every panel
        for a in labels:
            for b in labels:
                if a < b:
                    assert not per_run[a] & per_run[b], (view.name, a, b, per_run)
        checked += 1
    assert checked >= 13
    tabs = blueprint.root_container.contents[0]
    first = [str(v.name) for v in blueprint_views(tabs.contents[0])]
    assert [name[:8] for name in first] == [
        "(a) pitc", "(b) yaw ", "(e) pitc", "(f) yaw ", "(g, h) c", "(i, j) a",
    ]  # fmt: skip
