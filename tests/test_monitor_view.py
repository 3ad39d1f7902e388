"""The terminal view's loop timing over the last second (``heli monitor``)."""

from __future__ import annotations

import pytest

from heli_service.cli.monitor_view import TIMING_WINDOW_S, LoopTiming


def test_lateness_percentiles_and_misses_over_the_last_second():
    """100 samples of lateness 0..99 µs and compute 10 µs within the window; a 1 kHz period
    (1000 µs) is missed by none, a 60 µs one by the 50 whose lateness is over 50 µs; samples
    older than the window are dropped."""
    timing = LoopTiming()
    timing.add(0.5, 0.0, now=0.0)  # long gone by t = 2 s
    for k in range(100):
        timing.add(k * 1e-6, 10e-6, now=2.0 - TIMING_WINDOW_S / 2 + k * 1e-4)
    p50, p99, misses = timing.summary(1e-3, now=2.0)
    assert p50 == pytest.approx(49.5e-6) and p99 == pytest.approx(98.01e-6)  # linear rule
    assert misses == 0
    assert timing.summary(60e-6, now=2.0)[2] == 49  # lateness 51..99 µs, + 10 µs > 60 µs
    assert timing.summary(None, now=2.0)[2] is None  # no known period: misses unknown
    assert timing.summary(1e-3, now=2.0 + TIMING_WINDOW_S) == (None, None, None)
