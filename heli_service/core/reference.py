"""Reference trajectories x_d(t) with analytic ẋ_d and ẍ_d (rad, rad/s, rad/s²).

Each reference is a small frozen object with ``at(t)`` returning a :class:`RefSample`.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol


class RefSample(NamedTuple):
    """Reference at one instant: angles [rad], rates [rad/s], accelerations [rad/s²]."""

    pitch: float
    yaw: float
    pitch_rate: float
    yaw_rate: float
    pitch_acc: float
    yaw_acc: float


class Reference(Protocol):
    """Anything with ``at(t) -> RefSample`` (t in s since the run started)."""

    def at(self, t: float) -> RefSample: ...


@dataclass(frozen=True, slots=True)
class Sine:
    """x_d = offset + amplitude · sin(ω t + phase) per axis; the paper uses π/12, π/9, ω = 1."""

    pitch_amplitude: float = math.pi / 12
    yaw_amplitude: float = math.pi / 9
    frequency_rad_s: float = 1.0
    pitch_offset: float = 0.0
    yaw_offset: float = 0.0
    phase_rad: float = 0.0

    def at(self, t: float) -> RefSample:
        w = self.frequency_rad_s
        s = math.sin(w * t + self.phase_rad)
        c = math.cos(w * t + self.phase_rad)
        ap, ay = self.pitch_amplitude, self.yaw_amplitude
        return RefSample(
            self.pitch_offset + ap * s,
            self.yaw_offset + ay * s,
            ap * w * c,
            ay * w * c,
            -ap * w * w * s,
            -ay * w * w * s,
        )


@dataclass(frozen=True, slots=True)
class Hold:
    """A constant set-point."""

    pitch: float = 0.0
    yaw: float = 0.0

    def at(self, t: float) -> RefSample:
        return RefSample(self.pitch, self.yaw, 0.0, 0.0, 0.0, 0.0)


def smoothstep(u: float) -> tuple[float, float, float]:
    """Quintic smooth step s(u) = 10u³ − 15u⁴ + 6u⁵ on [0, 1] with s′ and s″ (C² at both ends)."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    u2 = u * u
    return (
        u2 * u * (10.0 - 15.0 * u + 6.0 * u2),
        30.0 * u2 * (1.0 - u) * (1.0 - u),
        60.0 * u * (1.0 - u) * (1.0 - 2.0 * u),
    )


@dataclass(frozen=True, slots=True)
class Steps:
    """Piecewise-constant set-points joined by quintic smooth steps.

    ``times_s[i]`` is when the move to ``(pitch[i], yaw[i])`` starts; each move lasts
    ``transition_s``. Before the first time the reference holds ``(initial_pitch, initial_yaw)``.
    ``times_s`` is non-decreasing (``[reference]`` validation refuses anything else).
    """

    times_s: Sequence[float] = (1.0,)
    pitch: Sequence[float] = (0.2,)
    yaw: Sequence[float] = (0.3,)
    transition_s: float = 1.0
    initial_pitch: float = 0.0
    initial_yaw: float = 0.0

    def __str__(self) -> str:
        # events and logs: a line, not the 3 × 64 numbers the repr holds (~0.2 ms to format)
        n = len(self.times_s)
        span = f"{self.times_s[0]:g} s" if n == 1 else f"{self.times_s[0]:g}–{self.times_s[-1]:g} s"
        return (
            f"Steps({n} move{'s' if n != 1 else ''} at {span}, last to pitch {self.pitch[-1]:g}, "
            f"yaw {self.yaw[-1]:g} rad, transition {self.transition_s:g} s)"
        )

    def at(self, t: float) -> RefSample:
        # Superpose one smooth increment per move, so overlapping moves stay C². The moves
        # already over add up to the last one's set-point, so only those still under way are
        # summed: bisection makes a sample O(log n) in the moves, not O(n).
        k1, k2 = 1.0 / self.transition_s, 1.0 / self.transition_s**2
        times, pitch, yaw = self.times_s, self.pitch, self.yaw
        begun = bisect_right(times, t)
        # over: (t - start)·k1 ≥ 1, smoothstep's own test, so the two agree at the boundary
        over = bisect_left(times, True, hi=begun, key=lambda start: (t - start) * k1 < 1.0)
        if over:
            p, y = pitch[over - 1], yaw[over - 1]
        else:
            p, y = self.initial_pitch, self.initial_yaw
        dp = dy = ap = ay = 0.0
        prev_p, prev_y = p, y
        for i in range(over, begun):
            s, ds, dds = smoothstep((t - times[i]) * k1)
            step_p, step_y = pitch[i] - prev_p, yaw[i] - prev_y
            p += step_p * s
            y += step_y * s
            dp += step_p * ds * k1
            dy += step_y * ds * k1
            ap += step_p * dds * k2
            ay += step_y * dds * k2
            prev_p, prev_y = pitch[i], yaw[i]
        return RefSample(p, y, dp, dy, ap, ay)
