"""Encoder calibration and velocity estimation shared by every hardware-like driver.

The rig measures angles with quadrature encoders (pitch 4096, yaw 8192 counts/rev) and no
rates: θ̇, φ̇ come from a first-order filtered derivative of the angles (DESIGN §2-3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

PITCH_COUNTS_PER_REV = 4096
YAW_COUNTS_PER_REV = 8192
#: pitch at rest, where the encoder count is zeroed [deg]: −40.5° in one copy of Quanser's
#: setup script, −30° and −47° in others; it is per rig (``heli rig check`` confirms it)
PITCH_REST_DEG = -40.5
PITCH_REST_RAD = math.radians(PITCH_REST_DEG)  #: the same [rad]
VELOCITY_CUTOFF_HZ = 50.0  #: default cut-off of the filtered derivative giving the rates [Hz]


def rest_on_pitch_stop(pitch: float, pitch_rate: float) -> tuple[float, float]:
    """(θ [rad], θ̇ [rad/s]) after the rig's mechanical stop: the body cannot pitch below
    its rest position; moving down onto it, it stops there (an inelastic contact)."""
    if pitch <= PITCH_REST_RAD and pitch_rate <= 0.0:
        return PITCH_REST_RAD, 0.0
    return pitch, pitch_rate


@dataclass(frozen=True, slots=True)
class EncoderCalibration:
    """Counts → angles: θ = s_p · counts · 2π/N_p + θ_rest, φ = s_y · counts · 2π/N_y."""

    pitch_counts_per_rev: int = PITCH_COUNTS_PER_REV
    yaw_counts_per_rev: int = YAW_COUNTS_PER_REV
    pitch_zero_rad: float = PITCH_REST_RAD  #: θ at count 0 [rad]
    #: +1 or −1, per the rig's wiring. −1 is Quanser's standard: its ``setup_heli_2d`` scripts
    #: have ``K_EC_P = −2π/(4·1024)`` (the pitch count falls as the nose rises); confirm it on
    #: each rig with ``heli rig check``
    pitch_sign: int = -1
    yaw_sign: int = 1  #: Quanser's ``K_EC_Y = +2π/(8·1024)``

    def angles(self, pitch_counts: int, yaw_counts: int) -> tuple[float, float]:
        """Encoder counts → (θ, φ) [rad]."""
        return (
            self.pitch_sign * pitch_counts * (2.0 * math.pi / self.pitch_counts_per_rev)
            + self.pitch_zero_rad,
            self.yaw_sign * yaw_counts * (2.0 * math.pi / self.yaw_counts_per_rev),
        )

    def counts(self, pitch: float, yaw: float) -> tuple[int, int]:
        """(θ, φ) [rad] → the counts an encoder would show (rounded to the nearest count)."""
        return (
            round(
                self.pitch_sign
                * (pitch - self.pitch_zero_rad)
                * self.pitch_counts_per_rev
                / (2.0 * math.pi)
            ),
            round(self.yaw_sign * yaw * self.yaw_counts_per_rev / (2.0 * math.pi)),
        )


class VelocityFilter:
    """Filtered derivative of two angles: r_k = a r_(k−1) + (1 − a)(x_k − x_(k−1))/Ts.

    ``a = exp(−2π f_c Ts)``: a first-order low-pass at ``cutoff_hz`` on the backward
    difference. The first sample gives rate 0 (nothing to differentiate yet).
    """

    def __init__(self, period_s: float, cutoff_hz: float) -> None:
        self.period_s = period_s
        self.a = math.exp(-2.0 * math.pi * cutoff_hz * period_s)
        self._last: tuple[float, float] | None = None
        self.rates = (0.0, 0.0)

    def update(self, pitch: float, yaw: float, dt_s: float | None = None) -> tuple[float, float]:
        """Feed the angles [rad] of a new sample; returns the rates [rad/s]."""
        if self._last is not None:
            dt = dt_s or self.period_s
            a = self.a
            self.rates = (
                a * self.rates[0] + (1 - a) * (pitch - self._last[0]) / dt,
                a * self.rates[1] + (1 - a) * (yaw - self._last[1]) / dt,
            )
        self._last = (pitch, yaw)
        return self.rates
