"""The real rig through a Quanser HIL card (Q8-USB, ...) and Quanser's ``quanser.hardware`` API.

Quanser's Python API is part of the Quanser SDK / QUARC and is not on PyPI; it is imported
only when this driver is opened, and its absence is a one-line :class:`DriverError`.

How the card is used (DESIGN §2, §4, §7):

* **Encoders** (pitch 4096, yaw 8192 counts/rev) are zeroed when the driver opens: *the
  helicopter must be resting on its stop at −40.5° pitch when the driver starts*; angles are
  :class:`~drivers.calibration.EncoderCalibration` of the counts, rates a
  :class:`~drivers.calibration.VelocityFilter` of the angles (the rig measures no rates).
* **Timing is the card's**: a hardware-timed encoder reader task samples at ``1/period_s`` on
  ``Clock.HARDWARE_CLOCK_0`` and :meth:`read` blocks in ``task_read_encoder`` until the next
  sample, so the card paces the control loop; a measurement's time is its sample index ×
  ``period_s``.
* **Outputs**: motor volts are clamped to ``limits`` (NaN → 0 V) whatever the controller asks,
  divided by the amplifier gain and written to the two analog outputs.
* **Watchdog**: the card's watchdog is armed with a 0 V expiration state on both analog
  outputs and reloaded with every :meth:`write`; if the host stops writing for longer than
  ``card.watchdog_s`` the card itself zeroes the motors, and the next :meth:`write` raises.

The encoder task and the watchdog start with the first :meth:`read` (or :meth:`start`), not in
the constructor: between opening the driver and the first sample the control loop builds its
controller and starts its recorder, which can take longer than the watchdog timeout or than
the task buffer holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from drivers.base import RIG_LIMITS, Measurement, VoltageLimits
from drivers.calibration import VELOCITY_CUTOFF_HZ, EncoderCalibration, VelocityFilter
from heli_service.errors import DriverError

MISSING_SDK = (
    "the Quanser HIL driver needs Quanser's Python API (quanser.hardware, part of the Quanser "
    "SDK / QUARC; not on PyPI): install it from Quanser, or use --plant sim / --plant serial"
)
#: ``num_samples`` of a task that runs until stopped, if the API has no ``HIL.INFINITE``
_RUN_UNTIL_STOPPED = 2**31 - 1


def load_hil_module() -> ModuleType:
    """Quanser's ``quanser.hardware``, or a :class:`DriverError` saying how to get it."""
    try:
        from quanser import hardware
    except ImportError:
        raise DriverError(MISSING_SDK) from None
    except OSError as exc:  # the wrapper loads Quanser's native HIL library at import time
        raise DriverError(
            f"Quanser's Python API is installed but its HIL runtime library could not be loaded"
            f" ({_one_line(str(exc))}): install or repair the Quanser SDK / QUARC runtime"
        ) from None
    return hardware


def _one_line(text: str) -> str:
    return " ".join(text.split())


@dataclass(frozen=True, slots=True)
class QuanserCard:
    """Which Quanser HIL card, how it is wired to the rig and how it guards it.

    The config's ``[plant.quanser]`` takes its defaults from here; :class:`QuanserHILDriver`
    checks them against the sample period and the voltage limits before touching the card.
    """

    #: Quanser's board type string, e.g. ``"q8_usb"``, ``"q2_usb"``, ``"qpid_e"``
    card_type: str = "q8_usb"
    #: which board of that type, as Quanser numbers them: ``"0"`` is the first
    card_id: str = "0"
    encoder_channels: tuple[int, int] = (0, 1)  #: encoder inputs (pitch, yaw)
    #: analog outputs (pitch motor, yaw motor), wired to the amplifier inputs
    analog_channels: tuple[int, int] = (0, 1)
    #: the card zeroes its outputs when not reloaded for this long [s]; must exceed the
    #: sample period (0.1 s = 100 samples at 1 kHz: a host stall, not a late sample)
    watchdog_s: float = 0.1
    #: motor volts per DAC volt of the power amplifier between the card and the motors (a
    #: Quanser VoltPAQ is switchable ×1 / ×3; the ±24 V rig needs ×3 since the card's DAC
    #: gives ±10 V). Check the amplifier: a wrong gain scales every applied voltage
    amplifier_gain: float = 3.0
    #: output range ± of the card's DAC [V] (a Q8-USB's); limits / amplifier_gain must fit
    dac_range_v: float = 10.0


class QuanserHILDriver:
    """The 2-DOF helicopter on a Quanser HIL card (see the module docstring).

    Parameters
    ----------
    card:
        Which card, its channels, watchdog timeout, amplifier gain and DAC range.
    period_s:
        Sample period [s]; the encoder task runs at ``1/period_s`` Hz (1 ms: QUARC's 1 kHz).
    limits:
        Motor voltage limits [V] enforced here; default the rig's ±24 V pitch, ±15 V yaw.
    calibration:
        Encoder counts → angles; default 4096 / 8192 counts/rev with pitch 0 count = −40.5°.
    velocity_cutoff_hz:
        Cut-off [Hz] of the filtered derivative giving the rates.
    hil_module:
        Stands in for ``quanser.hardware`` (tests pass a fake); ``None`` imports Quanser's.
    """

    kind = "quanser"

    def __init__(
        self,
        card: QuanserCard = QuanserCard(),
        period_s: float = 1e-3,
        *,
        limits: VoltageLimits = RIG_LIMITS,
        calibration: EncoderCalibration | None = None,
        velocity_cutoff_hz: float = VELOCITY_CUTOFF_HZ,
        hil_module: Any = None,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise DriverError(f"period_s must be a positive number of seconds, got {period_s}")
        if not (math.isfinite(card.watchdog_s) and card.watchdog_s > period_s):
            raise DriverError(
                f"watchdog_s ({card.watchdog_s} s) must be longer than one sample"
                f" period ({period_s} s)"
            )
        for name, chans in (
            ("encoder_channels", card.encoder_channels),
            ("analog_channels", card.analog_channels),
        ):
            if len(chans) != 2 or len(set(chans)) != 2 or min(chans) < 0:
                raise DriverError(
                    f"{name} must be two distinct channel numbers, got {tuple(chans)}"
                )
        gain, dac_range_v = card.amplifier_gain, card.dac_range_v
        if not (math.isfinite(gain) and gain > 0):
            raise DriverError(f"amplifier_gain must be positive, got {gain}")
        peak = max(abs(limits.pitch_min), limits.pitch_max, abs(limits.yaw_min), limits.yaw_max)
        if peak / gain > dac_range_v:
            raise DriverError(
                f"voltage limits up to {peak:g} V need {peak / gain:.3g} V from the card"
                f" at amplifier gain {gain:g}, beyond its ±{dac_range_v:g} V DAC range;"
                " fix amplifier_gain or the limits"
            )
        self.card = card
        self.period_s = float(period_s)
        self.limits = limits
        self.calibration = calibration or EncoderCalibration()
        self.applied = (0.0, 0.0)  #: last motor voltages written [V]
        self._velocity = VelocityFilter(self.period_s, velocity_cutoff_hz)
        self._hil = hil_module if hil_module is not None else load_hil_module()
        self._enc_channels = np.array(card.encoder_channels, dtype=np.uint32)
        self._ao_channels = np.array(card.analog_channels, dtype=np.uint32)
        self._counts = np.zeros(2, dtype=np.int32)
        self._volts = np.zeros(2, dtype=np.float64)
        self._zero_volts = np.zeros(2, dtype=np.float64)
        self._samples = 0  #: samples read from the card (the card's clock)
        self._reloads = 0
        self._started = False
        self._task: Any = None
        self._board: Any = None
        self._open()

    # --- life cycle --------------------------------------------------------------------------

    @property
    def _name(self) -> str:
        return f"Quanser {self.card.card_type} #{self.card.card_id}"

    def _message(self, exc: BaseException) -> str:
        try:
            text = exc.get_error_message()  # type: ignore[attr-defined]
        except Exception:
            text = ""
        code = getattr(exc, "error_code", None)
        text = _one_line(str(text)) or "unknown HIL error"
        return f"{text} (HIL error {code})" if code is not None else text

    def _open(self) -> None:
        hil = self._hil
        try:
            board = hil.HIL()
            board.open(self.card.card_type, self.card.card_id)
        except hil.HILError as exc:
            raise DriverError(
                f"cannot open the {self._name}: {self._message(exc)}; check that the card is"
                " connected and powered, and that no QUARC model or other program holds it"
            ) from None
        self._board = board
        step = "writing 0 V"
        try:
            board.write_analog(self._ao_channels, 2, self._zero_volts)
            step = "zeroing the encoders (the helicopter must rest at -40.5 deg pitch)"
            board.set_encoder_counts(self._enc_channels, 2, np.zeros(2, dtype=np.int32))
            step = "setting the watchdog's 0 V expiration state"
            board.watchdog_set_analog_expiration_state(self._ao_channels, 2, self._zero_volts)
            step = "creating the encoder task"
            rate = 1.0 / self.period_s
            samples_in_buffer = max(2, math.ceil(rate / 10.0))  # 0.1 s of samples
            self._task = board.task_create_encoder_reader(samples_in_buffer, self._enc_channels, 2)
        except hil.HILError as exc:
            self._release()
            raise DriverError(f"{self._name}: {step} failed: {self._message(exc)}") from None

    def start(self) -> None:
        """Arm the watchdog and start the hardware-timed encoder task (the first read does it)."""
        if self._started:
            return
        board = self._require_board()
        hil = self._hil
        try:
            board.watchdog_start(float(self.card.watchdog_s))
            infinite = getattr(hil.HIL, "INFINITE", _RUN_UNTIL_STOPPED)
            board.task_start(self._task, hil.Clock.HARDWARE_CLOCK_0, 1.0 / self.period_s, infinite)
        except hil.HILError as exc:
            raise DriverError(
                f"{self._name}: starting the encoder task and watchdog failed: {self._message(exc)}"
            ) from None
        self._started = True

    def _require_board(self) -> Any:
        if self._board is None:
            raise DriverError(f"the {self._name} driver is closed")
        return self._board

    def _expired(self) -> bool:
        """Whether the card is in watchdog mode (its outputs held at the 0 V expiration state)."""
        try:
            return bool(self._started and self._board.watchdog_is_expired())
        except Exception:
            return False

    def _board_gone(self) -> bool:
        try:
            return self._board is None or not self._board.is_valid()
        except Exception:
            return True

    def _expired_error(self) -> DriverError:
        return DriverError(
            f"the card's watchdog expired: outputs were zeroed by the card (no output for more than"
            f" {self.card.watchdog_s * 1e3:.0f} ms: the host stalled); stop and check the host's"
            " load, or raise the watchdog timeout"
        )

    # --- the Driver interface ----------------------------------------------------------------

    def read(self) -> Measurement:
        """The next sample of the card's encoder task (blocks until the card has taken it)."""
        board = self._require_board()
        if not self._started:
            self.start()
        try:
            got = board.task_read_encoder(self._task, 1, self._counts)
        except self._hil.HILError as exc:
            raise DriverError(
                f"{self._name}: reading the encoders failed: {self._message(exc)}"
                " (if the task buffer overflowed, the host fell behind the card's sampling)"
            ) from None
        if got < 1:
            raise DriverError(f"{self._name}: the encoder task stopped delivering samples")
        t = self._samples * self.period_s
        self._samples += 1
        pitch, yaw = self.calibration.angles(int(self._counts[0]), int(self._counts[1]))
        pitch_rate, yaw_rate = self._velocity.update(pitch, yaw)
        return Measurement(t, pitch, yaw, pitch_rate, yaw_rate)

    def write(self, v_pitch: float, v_yaw: float) -> tuple[float, float]:
        """Reload the watchdog, then apply the clamped motor voltages [V]; returns them."""
        board = self._require_board()
        applied = self.limits.clamp(v_pitch, v_yaw)
        hil = self._hil
        if self._started:
            try:
                reloaded = board.watchdog_reload()
            except hil.HILError as exc:
                raise DriverError(
                    f"{self._name}: reloading the watchdog failed: {self._message(exc)}"
                ) from None
            if not reloaded:
                raise self._expired_error()
            self._reloads += 1
        self._volts[0] = applied[0] / self.card.amplifier_gain
        self._volts[1] = applied[1] / self.card.amplifier_gain
        try:
            board.write_analog(self._ao_channels, 2, self._volts)
        except hil.HILError as exc:
            if self._expired():
                raise self._expired_error() from None
            raise DriverError(
                f"{self._name}: writing the motor voltages failed: {self._message(exc)}"
            ) from None
        self.applied = applied
        return applied

    def safe(self) -> None:
        """Write 0 V to both motors.

        Silent if the card is already gone (closed or unplugged: nothing left to command) or in
        watchdog mode (the card holds its outputs at the 0 V expiration state); any other
        failure is a :class:`DriverError`, since 0 V could not be confirmed. The watchdog keeps
        running: a driver left idle after this for longer than the timeout puts the card in
        watchdog mode (still 0 V), so use one driver per run and :meth:`close` it.
        """
        if self._board is None:
            return
        try:
            self._board.write_analog(self._ao_channels, 2, self._zero_volts)
        except self._hil.HILError as exc:
            if self._board_gone() or self._expired():
                return
            raise DriverError(
                f"{self._name}: writing 0 V failed: {self._message(exc)}; switch the amplifier off"
            ) from None
        self.applied = (0.0, 0.0)

    def close(self) -> None:
        """0 V, stop and delete the task, stop and clear the watchdog, close the card.

        Idempotent. Everything is released even if a step fails; the first failure is then
        raised as a :class:`DriverError`.
        """
        if self._board is None:
            return
        errors: list[str] = []
        try:
            self.safe()
        except DriverError as exc:
            errors.append(str(exc))
        errors.extend(self._release())
        if errors:
            raise DriverError(errors[0])

    def _release(self) -> list[str]:
        board, hil = self._board, self._hil
        if board is None:
            return []
        errors: list[str] = []
        gone = self._board_gone()

        def attempt(what: str, fn: Any, *args: Any) -> None:
            try:
                fn(*args)
            except hil.HILError as exc:
                if not gone:
                    errors.append(f"{self._name}: {what} failed: {self._message(exc)}")

        if self._task is not None:
            if self._started:
                attempt("stopping the encoder task", board.task_stop, self._task)
            attempt("deleting the encoder task", board.task_delete, self._task)
            self._task = None
        if self._started:
            attempt("stopping the watchdog", board.watchdog_stop)
            attempt("clearing the watchdog", board.watchdog_clear)
            # out of watchdog mode, the outputs accept writes again: make sure they are 0 V
            attempt("writing 0 V", board.write_analog, self._ao_channels, 2, self._zero_volts)
        attempt("closing the card", board.close)
        self._board = None
        self._started = False
        self.applied = (0.0, 0.0)
        return errors

    # --- extras ---------------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """Counters for the run's summary (the loop reports them as a ``driver`` event)."""
        return {
            "samples": self._samples,
            "watchdog_reloads": self._reloads,
            "watchdog_timeout_s": self.card.watchdog_s,
        }

    def __enter__(self) -> QuanserHILDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
