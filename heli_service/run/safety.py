"""Safety (DESIGN §7): the checks before a start, of a new reference, and of every sample."""

from __future__ import annotations

import math
from collections import deque

from heli_service.config import Config, ReferenceConfig
from heli_service.errors import ConfigError, SafetyTrip

MAX_SAMPLES = 3_600_000  # 1 h at 1 kHz: the in-memory result stays below ~0.7 GB


def check_start(cfg: Config) -> None:
    """Refuse a start outside the safety envelope before anything is energised.

    On hardware x0 is whatever the rig is at: its first measurement is checked instead. An
    x0 below the simulated mechanical stop is refused by the simulator itself when
    :func:`~heli_service.run.plant.open_plant` builds it, right after this check.
    """
    pitch, yaw = cfg.run.x0[0], cfg.run.x0[1]
    s = cfg.safety
    if cfg.plant.kind.hardware:
        pitch = yaw = 0.0
    if abs(pitch) > s.pitch_limit_rad:
        raise ConfigError(
            f"initial pitch {pitch:.3f} rad is outside the envelope ±{s.pitch_limit_rad:.3f} rad;"
            " change --x0 or safety.pitch_limit_rad"
        )
    if abs(yaw) > s.yaw_limit_rad:
        raise ConfigError(
            f"initial yaw {yaw:.3f} rad is outside the envelope ±{s.yaw_limit_rad:.3f} rad;"
            " change --x0 or safety.yaw_limit_rad"
        )
    n = round(cfg.run.duration_s * cfg.run.rate_hz)
    if n > MAX_SAMPLES:
        raise ConfigError(
            f"run.duration_s × run.rate_hz = {n} samples exceeds {MAX_SAMPLES}; shorten the run"
        )


def reference_reach(ref: ReferenceConfig) -> tuple[float, float]:
    """The largest |pitch|, |yaw| [rad] the reference will ask for."""
    if ref.kind == "sine":
        return abs(ref.pitch_offset) + abs(ref.pitch_amplitude), abs(ref.yaw_offset) + abs(
            ref.yaw_amplitude
        )
    if ref.kind == "hold":
        return abs(ref.pitch_offset), abs(ref.yaw_offset)
    return (
        max([abs(ref.pitch_offset), *map(abs, ref.pitch)]),
        max([abs(ref.yaw_offset), *map(abs, ref.yaw)]),
    )


def check_reference(ref: ReferenceConfig, cfg: Config) -> None:
    """Refuse a reference that leads out of 90 % of the safety envelope."""
    pitch, yaw = reference_reach(ref)
    pitch_max, yaw_max = 0.9 * cfg.safety.pitch_limit_rad, 0.9 * cfg.safety.yaw_limit_rad
    if pitch > pitch_max:
        raise ConfigError(
            f"reference reaches pitch {pitch:.3f} rad; the limit is {pitch_max:.3f} rad"
        )
    if yaw > yaw_max:
        raise ConfigError(f"reference reaches yaw {yaw:.3f} rad; the limit is {yaw_max:.3f} rad")


class Supervisor:
    """Safety checks applied every sample, in sim as on the rig (DESIGN §7)."""

    def __init__(self, cfg: Config) -> None:
        self.pitch_limit = cfg.safety.pitch_limit_rad
        self.yaw_limit = cfg.safety.yaw_limit_rad
        self.miss_budget = cfg.safety.deadline_miss_budget
        self.miss_window_s = cfg.safety.deadline_miss_window_s
        self._recent_misses: deque[float] = deque()  #: sample times of the misses in the window

    def deadline_missed(self, t: float) -> None:
        """Count a late sample at ``t`` [s]; SafetyTrip when the window holds too many."""
        recent = self._recent_misses
        recent.append(t)
        while t - recent[0] >= self.miss_window_s:
            recent.popleft()
        if len(recent) > self.miss_budget:
            raise SafetyTrip(
                f"{len(recent)} deadline misses within {self.miss_window_s:g} s exceed the "
                f"budget of {self.miss_budget} (safety.deadline_miss_budget)"
            )

    def check_measurement(
        self, pitch: float, yaw: float, pitch_rate: float, yaw_rate: float
    ) -> None:
        if not (
            math.isfinite(pitch)
            and math.isfinite(yaw)
            and math.isfinite(pitch_rate)
            and math.isfinite(yaw_rate)
        ):
            raise SafetyTrip("measurement is not finite (NaN or inf)")
        if abs(pitch) > self.pitch_limit:
            raise SafetyTrip(f"pitch {pitch:.3f} rad left the envelope ±{self.pitch_limit:.3f} rad")
        if abs(yaw) > self.yaw_limit:
            raise SafetyTrip(f"yaw {yaw:.3f} rad left the envelope ±{self.yaw_limit:.3f} rad")
