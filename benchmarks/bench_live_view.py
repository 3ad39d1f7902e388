"""Benchmark: how far behind the rig the live web view is (``heli monitor --view --web``).

For each browser window size, ``tests/live_view.py`` serves, monitors with ``--view --web``,
makes a 2 s run and then one of ``--duration`` seconds (default 60) at 1 kHz, and opens a tab
of the web viewer in a real headless Chromium (software rendering, as on a machine without a
GPU) 5 s into it. Each half second it reads where the viewer's time cursor is
(``window._handle.viewer_state()``) against the rig's newest sample from its telemetry.

Prints per window size: when the view first came within 1 s of the rig (s into the run; the
page itself takes 15-20 s to load here), then the lag from there on: median, 90th percentile
and max over the readings, and the ratios of the sizes' medians. ``--hog`` runs the whole of
it beside a process that keeps one core busy.

Also prints, over the same stretch, the viewer's frames per second (its requestAnimationFrame
callbacks, counted in the page) and the longest gap between two frames: the time cursor only
moves at a frame, so the lag is at least that gap.

Run: ``.venv/bin/python benchmarks/bench_live_view.py [--duration 60] [--hog] [--size 1600x1000]``.
Information only: the script exits 0 whatever it measures.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import live_view  # noqa: E402  (the scenario the tests use)

SIZES = ((1600, 1000), (1280, 720))
BUDGET_S = 1.0
#: Counts the page's frames: the wall-clock time [ms] of each requestAnimationFrame tick.
FRAME_COUNTER = """
(() => {
  window.__frames = [];
  const raf = window.requestAnimationFrame.bind(window);
  let last = -1;
  window.requestAnimationFrame = (cb) => raf((ts) => {
    if (ts !== last) { last = ts; window.__frames.push(Date.now()); }
    return cb(ts);
  });
})();
"""


def measure(
    width: int, height: int, duration_s: float
) -> tuple[float | None, np.ndarray, np.ndarray]:
    """When the view came within the budget, its lags from then on, and its frame times [s
    into the run] over the same stretch."""
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    try:
        browser = pw.chromium.launch(
            executable_path=live_view.CHROMIUM, args=live_view.CHROMIUM_ARGS, headless=True
        )
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.add_init_script(FRAME_COUNTER)
            with tempfile.TemporaryDirectory() as tmp:
                seen = live_view.watch(page, Path(tmp), run_s=duration_s, then_s=5.0)
            frames = np.array(page.evaluate("() => window.__frames || []")) / 1e3
        finally:
            browser.close()
    finally:
        pw.stop()
    caught_up, lags = seen.lags(BUDGET_S)
    # only the readings while the run was on (after it, the rig's newest sample stands still)
    during = [
        r.rig_s - r.cursor_s
        for r in seen.readings
        if caught_up is not None
        and caught_up <= r.at_s <= duration_s
        and r.active == seen.current
        and r.cursor_s is not None
    ]
    frames = frames - seen.started_wall
    if caught_up is not None:
        frames = frames[(frames >= caught_up) & (frames <= duration_s)]
    return caught_up, np.array(during if during else lags), frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--hog", action="store_true", help="beside a busy core")
    parser.add_argument("--size", help="only this window size, e.g. 1600x1000")
    args = parser.parse_args()
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.hog else None
    medians = {}
    try:
        print(
            f"live web view, {args.duration:g} s run at 1 kHz{' beside a busy core' if hog else ''}"
        )
        sizes = [tuple(map(int, args.size.split("x")))] if args.size else SIZES
        for width, height in sizes:
            caught_up, lags, frames = measure(width, height, args.duration)
            size = f"{width}x{height}"
            if caught_up is None or len(lags) == 0:
                print(f"  {size}: never within {BUDGET_S:g} s of the rig during the run")
                continue
            medians[size] = float(np.median(lags))
            print(
                f"  {size}: within {BUDGET_S:g} s {caught_up:.1f} s into the run; lag over "
                f"{len(lags)} readings: median {np.median(lags):.2f} s, "
                f"p90 {np.percentile(lags, 90):.2f} s, max {lags.max():.2f} s",
                flush=True,
            )
            if len(frames) > 1:
                print(
                    f"    viewer: {(len(frames) - 1) / (frames[-1] - frames[0]):.2f} frames/s, "
                    f"longest gap between frames {np.diff(frames).max():.2f} s"
                )
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    if len(medians) == 2:
        (a, ma), (b, mb) = medians.items()
        print(f"  median lag {a} / {b}: {ma / mb:.2f}")


if __name__ == "__main__":
    main()
