"""The driver interface the control loop talks to; it never knows which plant it has.

A driver reads the measured angles (with its own timestamp), writes two motor voltages
(clamped here, whatever the controller asks) and can bring the plant to 0 V.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol


class Measurement(NamedTuple):
    """What a driver returns each sample: its own clock [s] and the measured state."""

    time_s: float
    pitch: float  #: [rad], 0 = horizontal
    yaw: float  #: [rad]
    pitch_rate: float  #: [rad/s] (measured, or a filtered derivative of the angle)
    yaw_rate: float  #: [rad/s]


@dataclass(frozen=True, slots=True)
class VoltageLimits:
    """Per-axis amplifier limits [V]; may be asymmetric."""

    pitch_min: float = -24.0
    pitch_max: float = 24.0
    yaw_min: float = -24.0
    yaw_max: float = 24.0

    def clamp(self, v_pitch: float, v_yaw: float) -> tuple[float, float]:
        """The voltages that may reach the motors (NaN becomes 0 V)."""
        if v_pitch != v_pitch:
            v_pitch = 0.0
        if v_yaw != v_yaw:
            v_yaw = 0.0
        return (
            min(max(v_pitch, self.pitch_min), self.pitch_max),
            min(max(v_yaw, self.yaw_min), self.yaw_max),
        )


#: The real rig's amplifiers (DESIGN §2); the seed's simulation uses ±24 V on both axes.
RIG_LIMITS = VoltageLimits(-24.0, 24.0, -15.0, 15.0)

#: Serial DAQ link defaults (:mod:`drivers.serial_daq`), sized for a host on a shared 2-vCPU
#: machine (DESIGN §12), where a process is now and then held off its core for tens of ms:
#: the device zeroes its outputs after ``SERIAL_WATCHDOG_MS`` without a valid command (the
#: host died or hangs); the host stops after ``SERIAL_STALE_S`` without a valid answer (the
#: device died or hangs), before the watchdog would; an answer later than ``SERIAL_RETRY_S``
#: after its command is asked for again (a lost frame); ``SERIAL_BAUDRATE`` is the link's
#: speed [bit/s]. Here, not in serial_daq: the config reads them, and importing pyserial on
#: every start-up would cost ~17 ms.
SERIAL_BAUDRATE = 1_000_000
SERIAL_WATCHDOG_MS = 100
SERIAL_STALE_S = 0.05
SERIAL_RETRY_S = 0.0005


class Driver(Protocol):
    """Interface of every plant."""

    kind: str  #: "sim", "serial", "quanser", ...
    limits: VoltageLimits

    def read(self) -> Measurement:
        """Latest measurement (blocks until the sample's data is there)."""
        ...

    def write(self, v_pitch: float, v_yaw: float) -> tuple[float, float]:
        """Apply voltages [V]; returns what was actually applied after clamping."""
        ...

    def safe(self) -> None:
        """Bring the plant to its safe state (0 V on both motors)."""
        ...

    def close(self) -> None:
        """Release the device; implies :meth:`safe`."""
        ...
