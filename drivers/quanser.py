"""The real rig through a Quanser HIL card (Q8-USB, ...) and Quanser's ``quanser.hardware`` API.

Quanser's Python API is part of the Quanser SDK / QUARC and is not on PyPI; it is imported
only when this driver is opened, and its absence is a one-line :class:`DriverError`.

Vendor facts used here, and where they come from (checked against Quanser's own text, not
against this driver):

* [hil.py] Quanser's Python wrapper ``quanser/hardware/hil.py`` (its docstrings; copies in
  public repositories, e.g. DennisLank/BA_Quanser_WebApp): ``HIL.INFINITE = 0x7fffffff``;
  ``watchdog_set_analog_expiration_state``: "The Quanser Q8-series cards may be configured to
  reset the analog outputs to 0V. In this case, the digital outputs must also be configured to
  go tristate"; ``watchdog_start`` "should only be called after the expiration states have been
  configured"; ``watchdog_stop`` "does not clear the watchdog state if the watchdog has already
  expired"; ``watchdog_clear``: after expiry the watchdog "prevents further access to the
  hardware" until cleared; ``set_card_specific_options(options, size)``;
  ``get_integer_property(properties, num_properties, buffer)``; buffers go to C through
  ``ffi.from_buffer`` (channels uint32, volts float64, counts / enums / properties int32,
  digital values ``t_boolean`` = char, int8).
* [enumerations] ``quanser/common/enumerations.py``: error 614
  ``Q8_SERIES_EXPIRATIONS_NOT_CONFIGURED`` ("The Q8-series of boards requires that all analog
  and digital output channels be configured to be reset on watchdog expiration, not just some
  of the channels"), 599 ``HIL_WATCHDOG_CLEAR`` (watchdog_clear not supported by the card);
  ``quanser/hardware/enumerations.py``: ``DigitalState.TRISTATE = 2``,
  ``EncoderQuadratureMode.X4 = 4``, ``IntegerProperty.NUMBER_OF_ANALOG_OUTPUTS = 20``,
  ``NUMBER_OF_DIGITAL_OUTPUTS = 22``.
* [QUARC C] the C that QUARC generates for a ``q8_usb`` helicopter model (HIL Initialize block;
  public copies of ``helicopter.c`` / ``heli_q8.c``): ``hil_open``, then
  ``hil_set_card_specific_options(card, "update_rate=normal;decimation=1", 32)``,
  ``hil_watchdog_clear`` (tolerating "not supported"), analog output ranges, initial analog
  outputs, analog expiration states on all 8 outputs, digital directions / initial values /
  expiration states, encoder quadrature mode, encoder counts, then the encoder reader task.
* [HIL SDK Q8-USB page] ``docs.quanser.com/hil_sdk/documentation/q8_usb.html``: hardware clock 0
  reaches 1 kHz with the normal update rate.
* [sdk examples] ``quanser/quanser_sdk_examples`` ``python/hardware/position_control_example``:
  ``samples_in_buffer = ceil(0.1 * frequency)``, ``num_samples = HIL.INFINITE``, the
  ``task_read_encoder`` / ``write_analog`` loop.
* [setup_heli_2d] Quanser's ``setup_heli_2d*.m`` (2-DOF helicopter): ``K_EC_P = -2π/(4·1024)``,
  ``K_EC_Y = +2π/(8·1024)`` (pitch counts fall as the nose rises); amplifier gain 3 with a
  VoltPAQ, ``K_CABLE_P = 5``, ``K_CABLE_Y = 3`` with the older UPM amplifiers.

How the card is used (DESIGN §2, §4, §7):

* **Opening arms nothing**: the card is reset as QUARC does ([QUARC C]): card-specific options,
  watchdog cleared, every analog output's range and 0 V, the watchdog's expiration states on
  **every** analog output (0 V) and **every** digital output (tristate) as a Q8-series card
  requires ([hil.py], error 614), the amplifier-enable outputs low, quadrature X4, encoders
  zeroed. Channel counts come from the card (``get_integer_property``) unless
  ``[plant.quanser]`` gives them.
* **Encoders** (pitch 4096, yaw 8192 counts/rev) are zeroed when the driver opens: *the
  helicopter must be resting on its stop when the driver starts*; angles are
  :class:`~drivers.calibration.EncoderCalibration` of the counts (pitch sign −1 by default, as
  [setup_heli_2d]), rates a :class:`~drivers.calibration.VelocityFilter` of the angles.
* **Timing is the card's**: a hardware-timed encoder reader task samples at ``1/period_s`` on
  ``Clock.HARDWARE_CLOCK_0`` and :meth:`read` blocks in ``task_read_encoder`` until the next
  sample, so the card paces the control loop; a measurement's time is its sample index ×
  ``period_s``.
* **Outputs**: motor volts are clamped to ``limits`` (NaN → 0 V) whatever the controller asks,
  divided by each axis's amplifier gain and written to the two analog outputs.
* **Watchdog**: armed with the first :meth:`read` (or :meth:`start`) and reloaded with every
  :meth:`write`; if the host stops writing for longer than ``card.watchdog_s`` the card itself
  zeroes the outputs (and tristates the digital outputs, so the amplifier-enable lines drop),
  and the next :meth:`write` raises. The amplifier-enable outputs are driven high only once
  the watchdog and the task run, and low again on every way out (:meth:`close`, a failed start).

The encoder task and the watchdog start with the first :meth:`read` (or :meth:`start`), not in
the constructor: between opening the driver and the first sample the control loop builds its
controller and starts its recorder, which can take longer than the watchdog timeout or than
the task buffer holds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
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
#: ``num_samples`` of a task that runs until stopped ([hil.py]: ``HIL.INFINITE = 0x7fffffff``)
RUN_UNTIL_STOPPED = 0x7FFFFFFF
#: [QUARC C]: the Q8-USB's card-specific options a generated model sets at open (normal update
#: rate: hardware clock 0 reaches 1 kHz only with it, [HIL SDK Q8-USB page])
Q8_USB_OPTIONS = "update_rate=normal;decimation=1"
#: [enumerations] ``ErrorCode.HIL_WATCHDOG_CLEAR``: the card has no ``watchdog_clear``
#: (QUARC's generated code tolerates it); HIL errors are these codes negated
ERR_WATCHDOG_CLEAR_NOT_SUPPORTED = 599
#: [enumerations] ``ErrorCode.Q8_SERIES_EXPIRATIONS_NOT_CONFIGURED``
ERR_Q8_SERIES_EXPIRATIONS_NOT_CONFIGURED = 614
#: [hardware enumerations] values, used when the module lacks the named constant
_TRISTATE, _QUADRATURE_X4, _N_ANALOG_OUTPUTS, _N_DIGITAL_OUTPUTS = 2, 4, 20, 22

#: What each amplifier gives, for the one line that asks for the gains ([setup_heli_2d])
AMPLIFIER_GAINS_HELP = (
    "a VoltPAQ-X2 set to gain 3 gives pitch 3, yaw 3; Quanser's UPM amplifiers with their"
    " cables give pitch 5 (UPM-24-05), yaw 3 (UPM-15-03)"
)
MISSING_GAINS = (
    "a Quanser run needs [plant.quanser] pitch_amplifier_gain and yaw_amplifier_gain (motor V"
    f" per card V, read off the rig's amplifier; no default): {AMPLIFIER_GAINS_HELP}"
)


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
    #: motor volts per card volt of the pitch amplifier; no default (None): a run without it
    #: is refused (VoltPAQ-X2 at ×3: 3; UPM-24-05 with its cable: 5)
    pitch_amplifier_gain: float | None = None
    #: the same for the yaw amplifier (VoltPAQ-X2 at ×3: 3; UPM-15-03 with its cable: 3)
    yaw_amplifier_gain: float | None = None
    #: output range ± of the card's DAC [V] (a Q8-USB's), set on every analog output at open;
    #: limits / gain must fit in it
    dac_range_v: float = 10.0
    #: digital outputs wired to the amplifier's enable input ("Enable VoltPAQ" in Quanser's
    #: models): high once the watchdog runs, low on every way out; none by default
    enable_channels: tuple[int, ...] = ()
    #: analog / digital outputs the card has (all get an expiration state); None: ask the card
    analog_output_count: int | None = None
    digital_output_count: int | None = None
    #: ``set_card_specific_options`` at open (the Q8-USB's as QUARC sets them; a Q2-USB's are
    #: ``"d0=digital;d1=digital;led=auto;update_rate=normal;decimation=1"``); "" sets none
    card_options: str = Q8_USB_OPTIONS

    @property
    def name(self) -> str:
        """``"Quanser q8_usb #0"``: the card in messages."""
        return f"Quanser {self.card_type} #{self.card_id}"


def require_gains(card: QuanserCard) -> None:
    """Refuse (one line) a card whose amplifier gains are not set: they have no default."""
    if card.pitch_amplifier_gain is None or card.yaw_amplifier_gain is None:
        raise DriverError(MISSING_GAINS)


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
        require_gains(card)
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
        if len(set(card.enable_channels)) != len(card.enable_channels) or any(
            c < 0 for c in card.enable_channels
        ):
            raise DriverError(
                f"enable_channels must be distinct channel numbers, got {card.enable_channels}"
            )
        dac_range_v = card.dac_range_v
        gains = (float(card.pitch_amplifier_gain or 0.0), float(card.yaw_amplifier_gain or 0.0))
        for axis, gain, peak in (
            ("pitch", gains[0], max(-limits.pitch_min, limits.pitch_max)),
            ("yaw", gains[1], max(-limits.yaw_min, limits.yaw_max)),
        ):
            if not (math.isfinite(gain) and gain > 0):
                raise DriverError(f"{axis}_amplifier_gain must be positive, got {gain}")
            if peak / gain > dac_range_v:
                raise DriverError(
                    f"{axis} voltage limits up to {peak:g} V need {peak / gain:.3g} V from the"
                    f" card at amplifier gain {gain:g}, beyond its ±{dac_range_v:g} V DAC range;"
                    f" fix {axis}_amplifier_gain or the limits"
                )
        self.card = card
        self.period_s = float(period_s)
        self.limits = limits
        self.calibration = calibration or EncoderCalibration()
        self.applied = (0.0, 0.0)  #: last motor voltages written [V]
        self._gains = gains
        self._velocity = VelocityFilter(self.period_s, velocity_cutoff_hz)
        self._hil = hil_module if hil_module is not None else load_hil_module()
        self._enc_channels = np.array(card.encoder_channels, dtype=np.uint32)
        self._ao_channels = np.array(card.analog_channels, dtype=np.uint32)
        self._enable = np.array(card.enable_channels, dtype=np.uint32)
        self._counts = np.zeros(2, dtype=np.int32)
        self._volts = np.zeros(2, dtype=np.float64)
        self._zero_volts = np.zeros(2, dtype=np.float64)
        self._samples = 0  #: samples read from the card (the card's clock)
        self._reloads = 0
        self._watchdog_running = False  #: watchdog_start succeeded, watchdog_stop not yet
        self._task_running = False  #: task_start succeeded, task_stop not yet
        self._enabled = False  #: the amplifier-enable outputs were driven high
        self._task: Any = None
        self._board: Any = None
        self._open()

    # --- life cycle --------------------------------------------------------------------------

    @property
    def _name(self) -> str:
        return self.card.name

    @property
    def _started(self) -> bool:
        """Both the watchdog and the encoder task run: samples can be read."""
        return self._watchdog_running and self._task_running

    def _message(self, exc: BaseException) -> str:
        try:
            text = exc.get_error_message()  # type: ignore[attr-defined]
        except Exception:
            text = ""
        code = getattr(exc, "error_code", None)
        text = _one_line(str(text)) or "unknown HIL error"
        return f"{text} (HIL error {code})" if code is not None else text

    def _constant(self, group: str, name: str, value: int) -> int:
        """Quanser's enumeration constant ``group.name`` from the module, else its documented value."""
        return int(getattr(getattr(self._hil, group, None), name, value))

    def _output_counts(self, board: Any) -> tuple[int, int]:
        """(analog outputs, digital outputs) of the card: from the config, else from the card."""
        given = (self.card.analog_output_count, self.card.digital_output_count)
        if given[0] is not None and given[1] is not None:
            return given[0], given[1]
        properties = np.array(
            [
                self._constant("IntegerProperty", "NUMBER_OF_ANALOG_OUTPUTS", _N_ANALOG_OUTPUTS),
                self._constant("IntegerProperty", "NUMBER_OF_DIGITAL_OUTPUTS", _N_DIGITAL_OUTPUTS),
            ],
            dtype=np.int32,
        )
        values = np.zeros(2, dtype=np.int32)
        board.get_integer_property(properties, 2, values)
        return (
            given[0] if given[0] is not None else int(values[0]),
            given[1] if given[1] is not None else int(values[1]),
        )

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
        card = self.card
        step = "setting the card-specific options"
        try:
            # the order of QUARC's generated HIL Initialize ([QUARC C])
            if card.card_options:
                board.set_card_specific_options(card.card_options, len(card.card_options) + 1)
            step = "clearing the watchdog left by a previous program"
            try:
                board.watchdog_clear()
            except hil.HILError as exc:
                if getattr(exc, "error_code", None) != -ERR_WATCHDOG_CLEAR_NOT_SUPPORTED:
                    raise
            step = "counting the card's outputs"
            n_analog, n_digital = self._output_counts(board)
            for what, chans, n in (
                ("analog_channels", card.analog_channels, n_analog),
                ("enable_channels", card.enable_channels, n_digital),
            ):
                if any(c >= n for c in chans):
                    raise DriverError(
                        f"{self._name}: {what} {tuple(chans)} do not exist on a card with"
                        f" {n} outputs of that kind"
                    )
            all_analog = np.arange(n_analog, dtype=np.uint32)
            zeros = np.zeros(n_analog, dtype=np.float64)
            range_v = np.full(n_analog, card.dac_range_v, dtype=np.float64)
            step = "setting the analog output ranges"
            board.set_analog_output_ranges(all_analog, n_analog, -range_v, range_v)
            step = "writing 0 V"
            board.write_analog(all_analog, n_analog, zeros)
            # Q8-series: all analog outputs to 0 V *and* all digital outputs tristate, or
            # watchdog_start fails with error 614 ([hil.py], [enumerations])
            step = "setting the watchdog's 0 V expiration state on every analog output"
            board.watchdog_set_analog_expiration_state(all_analog, n_analog, zeros)
            if len(self._enable):
                step = "making the amplifier-enable channels digital outputs"
                board.set_digital_directions(
                    np.zeros(0, dtype=np.uint32), 0, self._enable, len(self._enable)
                )
                step = "writing the amplifier-enable outputs low"
                board.write_digital(
                    self._enable, len(self._enable), np.zeros(len(self._enable), dtype=np.int8)
                )
            if n_digital:
                step = "setting the watchdog's tristate expiration state on every digital output"
                tristate = self._constant("DigitalState", "TRISTATE", _TRISTATE)
                board.watchdog_set_digital_expiration_state(
                    np.arange(n_digital, dtype=np.uint32),
                    n_digital,
                    np.full(n_digital, tristate, dtype=np.int32),
                )
            step = "setting the encoders to 4X quadrature"
            x4 = self._constant("EncoderQuadratureMode", "X4", _QUADRATURE_X4)
            board.set_encoder_quadrature_mode(self._enc_channels, 2, np.full(2, x4, dtype=np.int32))
            step = "zeroing the encoders (the helicopter must rest on its stop)"
            board.set_encoder_counts(self._enc_channels, 2, np.zeros(2, dtype=np.int32))
            step = "creating the encoder task"
            rate = 1.0 / self.period_s
            samples_in_buffer = max(2, math.ceil(rate / 10.0))  # 0.1 s ([sdk examples])
            self._task = board.task_create_encoder_reader(samples_in_buffer, self._enc_channels, 2)
        except hil.HILError as exc:
            self._release()
            raise DriverError(f"{self._name}: {step} failed: {self._message(exc)}") from None
        except DriverError:
            self._release()
            raise

    def start(self) -> None:
        """Arm the watchdog, start the encoder task, enable the amplifier (the first read does it).

        If any of it fails, whatever had started is stopped again (task, watchdog, enable
        outputs) before the :class:`DriverError`: a failed start leaves the card disarmed at 0 V.
        """
        if self._started:
            return
        board = self._require_board()
        hil = self._hil
        step = "arming the watchdog"
        try:
            board.watchdog_start(float(self.card.watchdog_s))
            self._watchdog_running = True
            step = "starting the encoder task"
            infinite = getattr(hil.HIL, "INFINITE", RUN_UNTIL_STOPPED)
            board.task_start(self._task, hil.Clock.HARDWARE_CLOCK_0, 1.0 / self.period_s, infinite)
            self._task_running = True
            if len(self._enable):
                step = "enabling the amplifier"
                self._enabled = True  # before the call: a half-done write is undone too
                board.write_digital(
                    self._enable, len(self._enable), np.ones(len(self._enable), dtype=np.int8)
                )
        except hil.HILError as exc:
            message = f"{self._name}: {step} failed: {self._message(exc)}"
            if getattr(exc, "error_code", None) == -ERR_Q8_SERIES_EXPIRATIONS_NOT_CONFIGURED:
                message += (
                    " (a Q8-series card needs an expiration state on every analog and digital"
                    " output: check analog_output_count / digital_output_count)"
                )
            errors = self._disarm()
            if errors:
                message += f"; then {errors[0]}"
            raise DriverError(message) from None

    def _attempter(self, errors: list[str], gone: bool) -> Callable[..., None]:
        """``attempt(what, fn, *args)``: call ``fn``, and note its HILError in ``errors`` as
        one line (unless the board is ``gone``: then every call fails for that one reason)."""
        hil = self._hil

        def attempt(what: str, fn: Any, *args: Any) -> None:
            try:
                fn(*args)
            except hil.HILError as exc:
                if not gone:
                    errors.append(f"{self._name}: {what} failed: {self._message(exc)}")

        return attempt

    def _disarm(self) -> list[str]:
        """Undo :meth:`start`: enable outputs low, task stopped, watchdog stopped and cleared,
        0 V. Every step is tried whatever failed before; returns the failures."""
        board = self._board
        errors: list[str] = []
        gone = self._board_gone()

        attempt = self._attempter(errors, gone)

        def disable_amplifier() -> None:
            n = len(self._enable)
            attempt(
                "disabling the amplifier",
                board.write_digital,
                self._enable,
                n,
                np.zeros(n, dtype=np.int8),
            )

        self._enabled = self._enabled and not gone
        if self._enabled and not self._expired():  # expired: the card tristated them
            disable_amplifier()
            self._enabled = False
        if self._task_running:
            attempt("stopping the encoder task", board.task_stop, self._task)
            self._task_running = False
        if self._watchdog_running:
            attempt("stopping the watchdog", board.watchdog_stop)
            attempt("clearing the watchdog", board.watchdog_clear)
            self._watchdog_running = False
            # out of watchdog mode, the outputs accept writes again: make sure they are 0 V
            attempt("writing 0 V", board.write_analog, self._ao_channels, 2, self._zero_volts)
            if len(self._enable):  # tristated on expiry; written low again after the clear
                disable_amplifier()
        return errors

    def _require_board(self) -> Any:
        if self._board is None:
            raise DriverError(f"the {self._name} driver is closed")
        return self._board

    def _expired(self) -> bool:
        """Whether the card is in watchdog mode (its outputs held at the 0 V expiration state)."""
        try:
            return bool(self._watchdog_running and self._board.watchdog_is_expired())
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
        self._volts[0] = applied[0] / self._gains[0]
        self._volts[1] = applied[1] / self._gains[1]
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
        board = self._board
        if board is None:
            return []
        errors = self._disarm()
        gone = self._board_gone()

        attempt = self._attempter(errors, gone)

        if self._task is not None:
            attempt("deleting the encoder task", board.task_delete, self._task)
            self._task = None
        attempt("closing the card", board.close)
        self._board = None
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
