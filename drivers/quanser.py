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
  of the channels"), 599 ``HIL_WATCHDOG_CLEAR`` (watchdog_clear not supported by the card),
  602 ``DIGITAL_EXPIRATION_STATE_NOT_TRISTATE`` ("This board only supports resetting the
  digital outputs to tri-state when the watchdog expires"), 797
  ``DIGITAL_EXPIRATION_STATE_TRISTATE_INVALID`` ("The digital outputs may only be set high or
  low on watchdog expiration"); ``quanser/hardware/enumerations.py``: ``DigitalState.LOW = 0``,
  ``DigitalState.TRISTATE = 2``,
  ``EncoderQuadratureMode.X4 = 4``, ``IntegerProperty.NUMBER_OF_ANALOG_OUTPUTS = 20``,
  ``NUMBER_OF_DIGITAL_OUTPUTS = 22``.
* [QUARC C] the C that QUARC generates for a ``q8_usb`` helicopter model (HIL Initialize block;
  public copies of ``helicopter.c`` / ``heli_q8.c``): ``hil_open``, then
  ``hil_set_card_specific_options(card, "update_rate=normal;decimation=1", 32)``,
  ``hil_watchdog_clear`` (tolerating "not supported"), analog output ranges, initial analog
  outputs, analog expiration states on all 8 outputs, digital directions / initial values /
  expiration states, encoder quadrature mode, encoder counts, then the encoder reader task.
* [HIL SDK Q8-USB page] ``docs.quanser.com/hil_sdk/documentation/q8_usb.html``: hardware clock 0
  reaches 1 kHz with the normal update rate; eight analog outputs.
* [sdk examples] ``quanser/quanser_sdk_examples`` ``python/hardware/position_control_example``:
  ``samples_in_buffer = ceil(0.1 * frequency)``, ``num_samples = HIL.INFINITE``, and the loop
  that the task's blocking read paces alone (read, compute, ``write_analog``, read ...).
* [setup_heli_2d] Quanser's ``setup_heli_2d*.m`` (2-DOF helicopter): ``K_EC_P = -2π/(4·1024)``,
  ``K_EC_Y = +2π/(8·1024)`` (pitch counts fall as the nose rises); amplifier gain 3 with a
  VoltPAQ, ``K_CABLE_P = 5``, ``K_CABLE_Y = 3`` with the older UPM amplifiers; "YAW limited to
  15 V. PITCH limited to 24 V."
* [Q2-USB models] QUARC models Quanser ships for the Q2-USB (e.g. ``pid_q_torsion``, R2024a):
  card options ``d0=digital;d1=digital;led=auto;update_rate=normal``, 2 analog and 8 digital
  outputs, digital expiration state LOW (``DOWatchdog = 0``) with 0 V on the analog outputs.
* [QPID-e models] QUARC models for a ``qpid_e``: 8 analog outputs; their options string (759
  characters) restates the card's own defaults (encoder filters, polarities).
* [VoltPAQ models] Quanser's models with a VoltPAQ-X2/X4 (SRV02, rotary pendulum, torsion):
  ``'Enable VoltPAQ-X2,X4'`` writes ``[1 1 1 1]`` to digital outputs 0-3 every sample.

What the watchdog does, quoted (this driver relies on each line):

* [hil.py] ``watchdog_clear``: "When the watchdog timer expires, it prevents further access to
  the hardware after setting the outputs to the configured expiration states. In order to clear
  this "protected" state and allow access to the hardware again, the ``watchdog_clear``
  function must be called. This function [r]estores the hardware to its state prior to the
  watchdog timer expiring, if possible. For example, for the Q8-series cards it reprograms the
  digital directions and analog modes to their original values since these are reset by the
  watchdog expiration". What is restored is *directions and modes*: the analog outputs keep
  the 0 V the expiry wrote into them, so clearing after an expiry re-applies no voltage (and
  the first writes after it are 0 V and the enable lines low).
* [hil.py] ``watchdog_stop``: "Stopping the watchdog timer does not clear the watchdog state if
  the watchdog has already expired." Quanser's C docs (``hardware_watchdog_c.html``): after an
  expiry "the write will not succeed until the software has dealt with the fault condition and
  cleared the watchdog mode".
* [hil.py] ``close``: "Closes the HIL board." Quanser's documentation says nothing of what a
  close does to the outputs, so the driver never relies on it: outputs are 0 V (written, or
  held by an expiry) and the task and watchdog stopped before the card is closed, as QUARC's
  generated terminate code does (tasks stopped, final outputs written, tasks deleted, close).

How the card is used (DESIGN §2, §4, §7, §12):

* **Opening arms nothing**: the card is reset as QUARC does ([QUARC C]): its type's card
  options (:data:`CARDS`), watchdog cleared (599, not supported, tolerated), every analog
  output's range and 0 V, the watchdog's expiration states on **every** analog output (0 V)
  and **every** digital output (LOW where the card accepts it, tristate where it requires it:
  :class:`DigitalExpiry`), the amplifier-enable outputs low, quadrature X4, encoders zeroed.
  Channel counts come from the card (``get_integer_property``) unless ``[plant.quanser]``
  gives them.
* **Encoders** (pitch 4096, yaw 8192 counts/rev) are zeroed when the driver opens: *the
  helicopter must be resting on its stop when the driver starts*; angles are
  :class:`~drivers.calibration.EncoderCalibration` of the counts (pitch sign −1 by default, as
  [setup_heli_2d]), rates a :class:`~drivers.calibration.VelocityFilter` of the angles.
* **The card is the clock**: a hardware-timed encoder reader task samples at ``1/period_s`` on
  ``Clock.HARDWARE_CLOCK_0`` and :meth:`read` blocks in ``task_read_encoder`` until the next
  sample, so the card alone paces the control loop (``paced_by_hardware``: the loop runs no
  pacer of its own, [sdk examples]); a measurement's time is its sample index × ``period_s``.
  How long each sample had waited comes from :class:`~drivers.sample_clock.SampleClock`; a
  sample whose successor is already in the buffer is stale and is read past (counted in
  ``stale_samples``), so the loop always gets the newest.
* **Outputs**: motor volts are clamped to ``limits`` (NaN → 0 V) whatever the controller asks,
  divided by each axis's amplifier gain and written to the two analog outputs.
* **Watchdog**: armed with the first :meth:`read` (or :meth:`start`) and reloaded with every
  :meth:`write`; if the host stops writing for longer than ``card.watchdog_s`` the card itself
  zeroes the outputs and the next :meth:`write` (or read) raises. The amplifier-enable outputs
  are driven high only once the watchdog and the task run, and low again on every way out.
* **A teardown that cannot write 0 V** (:meth:`safe`) disables the amplifier if it can, lets the
  watchdog expire (no reload; bounded by ``watchdog_s`` + :data:`EXPIRY_MARGIN_S`) and only
  then stops and clears it: the card's own 0 V is in force before anything that could undo it.

The encoder task and the watchdog start with the first :meth:`read` (or :meth:`start`), not in
the constructor: between opening the driver and the first sample the control loop builds its
controller and starts its recorder, which can take longer than the watchdog timeout or than
the task buffer holds.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from drivers.base import RIG_LIMITS, Measurement, VoltageLimits
from drivers.calibration import VELOCITY_CUTOFF_HZ, EncoderCalibration, VelocityFilter
from drivers.sample_clock import SampleClock
from heli_service.errors import DriverError

MISSING_SDK = (
    "the Quanser HIL driver needs Quanser's Python API (quanser.hardware, part of the Quanser "
    "SDK / QUARC; not on PyPI): install it from Quanser, or use --plant sim / --plant serial"
)
#: ``num_samples`` of a task that runs until stopped ([hil.py]: ``HIL.INFINITE = 0x7fffffff``)
RUN_UNTIL_STOPPED = 0x7FFFFFFF
#: [enumerations] ``ErrorCode.HIL_WATCHDOG_CLEAR``: the card has no ``watchdog_clear``
#: (QUARC's generated code tolerates it); HIL errors are these codes negated
ERR_WATCHDOG_CLEAR_NOT_SUPPORTED = 599
#: [enumerations] ``ErrorCode.DIGITAL_EXPIRATION_STATE_NOT_TRISTATE``: the card (a Q8-series)
#: takes only tristate as the digital outputs' expiration state
ERR_DIGITAL_EXPIRATION_NOT_TRISTATE = 602
#: [enumerations] ``ErrorCode.Q8_SERIES_EXPIRATIONS_NOT_CONFIGURED``
ERR_Q8_SERIES_EXPIRATIONS_NOT_CONFIGURED = 614
#: [hardware enumerations] values, used when the module lacks the named constant
_LOW, _TRISTATE, _QUADRATURE_X4, _N_ANALOG_OUTPUTS, _N_DIGITAL_OUTPUTS = 0, 2, 4, 20, 22
#: how long past its timeout a teardown waits for the card's watchdog to expire [s] (a USB
#: card's own latency is a few ms; beyond this the watchdog is taken to have failed)
EXPIRY_MARGIN_S = 0.1


class DigitalExpiry(enum.Enum):
    """What a card's digital outputs (the amplifier-enable lines among them) do on expiry."""

    #: driven LOW: the documented state for this card ([Q2-USB models])
    LOW = "low"
    #: only tristate is allowed ([hil.py], error 602: the Q8-series); a tristated line may
    #: float high (the Q8's lines are "pulled high" as inputs), so the amplifier may stay
    #: enabled: the analog outputs' 0 V is then the only safe state (`heli rig check` step 5)
    TRISTATE = "tristate"
    #: LOW is asked; a card that answers 602 (a Q8-series) gets tristate, and says so
    LOW_ELSE_TRISTATE = "low, else tristate"


#: Quanser's ``DigitalState`` name and value of each expiration state the driver sets
_DIGITAL_STATES = {
    DigitalExpiry.LOW: ("LOW", _LOW),
    DigitalExpiry.TRISTATE: ("TRISTATE", _TRISTATE),
}


@dataclass(frozen=True, slots=True)
class CardModel:
    """What the driver knows of one type of Quanser card, and where each fact comes from."""

    #: ``set_card_specific_options`` at open ("" sends none: the card keeps its defaults)
    options: str
    #: analog / digital outputs, when the card cannot say (``get_integer_property`` is asked
    #: first); None: the card must say, or ``[plant.quanser]`` give them
    analog_outputs: int | None
    digital_outputs: int | None
    expiry: DigitalExpiry  #: the digital outputs' expiration state
    source: str  #: where these facts are from


#: The cards this driver knows, by Quanser's board type string. Another type is refused.
CARDS: dict[str, CardModel] = {
    "q8_usb": CardModel(
        options="update_rate=normal;decimation=1",
        analog_outputs=8,
        digital_outputs=8,
        expiry=DigitalExpiry.LOW_ELSE_TRISTATE,
        source="[QUARC C] options (normal update rate: 1 kHz on clock 0, [HIL SDK Q8-USB page]);"
        " 8 analog outputs [HIL SDK Q8-USB page]; whether the Q8-series rule (602: tristate"
        " only) covers the Q8-USB is not in Quanser's public text, so LOW is asked first",
    ),
    "q8": CardModel(
        options="",
        analog_outputs=8,
        digital_outputs=32,
        expiry=DigitalExpiry.TRISTATE,
        source="[hil.py]: the Q8-series resets analog outputs to 0 V only with the digital"
        " outputs tristate (errors 601, 602, 614)",
    ),
    "q2_usb": CardModel(
        options="d0=digital;d1=digital;led=auto;update_rate=normal",
        analog_outputs=2,
        digital_outputs=8,
        expiry=DigitalExpiry.LOW,
        source="[Q2-USB models]: options, 2 analog and 8 digital outputs, digital expiry LOW",
    ),
    "qpid_e": CardModel(
        options="",
        analog_outputs=8,
        digital_outputs=None,
        expiry=DigitalExpiry.LOW_ELSE_TRISTATE,
        source="[QPID-e models]: 8 analog outputs; their options restate the card's defaults, so"
        " none are sent; the digital output count is asked from the card",
    ),
}


def card_model(card_type: str) -> CardModel:
    """The :data:`CARDS` entry of ``card_type``, or a one-line :class:`DriverError` naming the
    known types."""
    try:
        return CARDS[card_type]
    except KeyError:
        raise DriverError(
            f"plant.quanser.card_type {card_type!r} is not a card this driver knows"
            f" ({', '.join(CARDS)}); use one of them, or add the card to drivers/quanser.py's"
            " CARDS with its documented options and watchdog rule"
        ) from None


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
    #: digital outputs wired to the amplifier's enable input (a VoltPAQ-X2/X4's "Enable" in
    #: Quanser's models: digital outputs 0-3, [VoltPAQ models]): high once the watchdog runs,
    #: low on every way out; none by default
    enable_channels: tuple[int, ...] = ()
    #: analog / digital outputs the card has (all get an expiration state); None: ask the card
    analog_output_count: int | None = None
    digital_output_count: int | None = None
    #: ``set_card_specific_options`` at open; None: the card type's own (:data:`CARDS`)
    card_options: str | None = None

    @property
    def name(self) -> str:
        """``"Quanser q8_usb #0"``: the card in messages."""
        return f"Quanser {self.card_type} #{self.card_id}"

    @property
    def model(self) -> CardModel:
        """What the driver knows of this card's type (:data:`CARDS`; DriverError if none)."""
        return card_model(self.card_type)

    @property
    def options(self) -> str:
        """The card-specific options sent at open: the config's, else the card type's."""
        return self.model.options if self.card_options is None else self.card_options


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
    host_clock:
        The host's monotonic clock [s] that times how long each sample waited
        (:class:`~drivers.sample_clock.SampleClock`); a simulated card whose time passes only
        while the host waits in a read is timed by its own clock.
    """

    kind = "quanser"
    #: :meth:`read` blocks until the card takes its next sample: the card is the loop's clock
    paced_by_hardware = True

    def __init__(
        self,
        card: QuanserCard = QuanserCard(),
        period_s: float = 1e-3,
        *,
        limits: VoltageLimits = RIG_LIMITS,
        calibration: EncoderCalibration | None = None,
        velocity_cutoff_hz: float = VELOCITY_CUTOFF_HZ,
        hil_module: Any = None,
        host_clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise DriverError(f"period_s must be a positive number of seconds, got {period_s}")
        self.model = card.model  # an unknown card type is refused here, before the SDK loads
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
        #: the digital outputs' expiration state the card took at open (LOW or TRISTATE)
        self.digital_expiry = DigitalExpiry.LOW
        #: how long the last sample read had waited in the task's buffer [s], by the card's clock
        self.sample_age_s = 0.0
        #: samples read past because a newer one was already waiting (each a missed sample)
        self.stale_samples = 0
        self._gains = gains
        self._velocity = VelocityFilter(self.period_s, velocity_cutoff_hz)
        self._clock = SampleClock(self.period_s)
        self._host_clock = host_clock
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
        #: the outputs are known to be 0 V: the last analog write was 0 V and succeeded, or the
        #: card's watchdog expired (it holds them at 0 V). False from before any other write.
        self._zero = True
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
        """(analog outputs, digital outputs) of the card: from the config, else from the card,
        else from :data:`CARDS` (a card that cannot say)."""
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
        try:
            board.get_integer_property(properties, 2, values)
            asked: tuple[int | None, int | None] = (int(values[0]), int(values[1]))
        except self._hil.HILError:
            asked = (self.model.analog_outputs, self.model.digital_outputs)
        counts = tuple(g if g is not None else a for g, a in zip(given, asked, strict=True))
        if counts[0] is None or counts[1] is None:
            raise DriverError(
                f"the {self._name} cannot say how many analog and digital outputs it has: set"
                " plant.quanser.analog_output_count and digital_output_count (every output"
                " gets a watchdog expiration state)"
            )
        return counts[0], counts[1]

    def _set_digital_expiry(self, board: Any, n_digital: int) -> None:
        """Every digital output's expiration state: LOW where the card accepts it, tristate
        where it requires it (:class:`DigitalExpiry`)."""
        channels = np.arange(n_digital, dtype=np.uint32)
        rule = self.model.expiry

        def expire_to(state: DigitalExpiry) -> None:
            name, documented = _DIGITAL_STATES[state]
            value = self._constant("DigitalState", name, documented)
            board.watchdog_set_digital_expiration_state(
                channels, n_digital, np.full(n_digital, value, dtype=np.int32)
            )
            self.digital_expiry = state

        if rule is DigitalExpiry.TRISTATE:
            expire_to(DigitalExpiry.TRISTATE)
            return
        try:
            expire_to(DigitalExpiry.LOW)
        except self._hil.HILError as exc:
            refused = getattr(exc, "error_code", None) == -ERR_DIGITAL_EXPIRATION_NOT_TRISTATE
            if rule is not DigitalExpiry.LOW_ELSE_TRISTATE or not refused:
                raise
            expire_to(DigitalExpiry.TRISTATE)  # a Q8-series card: the only state it takes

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
            options = card.options
            if options:
                board.set_card_specific_options(options, len(options) + 1)
            step = "clearing the watchdog left by a previous program"
            self._clear_watchdog(board)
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
            # every analog output to 0 V and every digital output an expiration state: a
            # Q8-series card refuses watchdog_start otherwise (614, [hil.py], [enumerations])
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
                step = "setting the watchdog's expiration state on every digital output"
                self._set_digital_expiry(board, n_digital)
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

    def _clear_watchdog(self, board: Any) -> None:
        """``watchdog_clear``, tolerating a card without it (599), as QUARC's code does."""
        try:
            board.watchdog_clear()
        except self._hil.HILError as exc:
            if getattr(exc, "error_code", None) != -ERR_WATCHDOG_CLEAR_NOT_SUPPORTED:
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

    def _disable_amplifier(self, attempt: Callable[..., None]) -> None:
        n = len(self._enable)
        if n:
            attempt(
                "disabling the amplifier",
                self._board.write_digital,
                self._enable,
                n,
                np.zeros(n, dtype=np.int8),
            )
        self._enabled = False

    def _disarm(self) -> list[str]:
        """Undo :meth:`start`: enable outputs low, task stopped, watchdog stopped and cleared,
        0 V. Every step is tried whatever failed before; returns the failures.

        The watchdog is stopped only once the outputs are known to be 0 V (written, or held by
        an expiry): else it is left to expire first (:meth:`await_expiry`), and if it never
        does it is left running, so that the card still zeroes them when it can.
        """
        board = self._board
        errors: list[str] = []
        gone = self._board_gone()
        attempt = self._attempter(errors, gone)
        expired = self._expired()
        if self._enabled and not gone and not expired:  # expired: the card set them already
            self._disable_amplifier(attempt)
        if self._watchdog_running and not gone and not (self._zero or expired):
            expired = self.await_expiry()
        if self._task_running:
            attempt("stopping the encoder task", board.task_stop, self._task)
            self._task_running = False
        if self._watchdog_running and not (self._zero or expired or gone):
            errors.append(self._no_expiry_error())
            return errors
        if self._watchdog_running:
            attempt("stopping the watchdog", board.watchdog_stop)
            attempt("clearing the watchdog", self._clear_watchdog, board)
            self._watchdog_running = False
            # cleared, the outputs accept writes again (the expiry's 0 V still on them,
            # [hil.py] watchdog_clear): confirm 0 V, then the enable lines low
            attempt("writing 0 V", board.write_analog, self._ao_channels, 2, self._zero_volts)
            if not gone and self._enable.size:
                self._disable_amplifier(attempt)
        return errors

    def await_expiry(self) -> bool:
        """Stop reloading and wait for the card's watchdog to expire (the card then holds every
        output at its 0 V expiration state); True once it has, False if it did not within
        ``watchdog_s`` + :data:`EXPIRY_MARGIN_S` (or is not running). Blocks in sleeps."""
        if not self._watchdog_running or self._board_gone():
            return False
        deadline = time.monotonic() + self.card.watchdog_s + EXPIRY_MARGIN_S
        while not self._expired():
            if time.monotonic() >= deadline:
                return False
            self._idle_sample()
        self._zero = True
        return True

    def _idle_sample(self) -> None:
        """Let one sample period pass without reloading the watchdog: a task read while the
        task runs (it blocks until the card's next sample, [hil.py]: "never ... longer than the
        requested number of samples times the sampling period"), else a sleep of one period."""
        if self._task_running:
            try:
                self._board.task_read_encoder(self._task, 1, self._counts)
                return
            except self._hil.HILError:
                pass  # refused once expired (the caller looks next), or the buffer overflowed
        time.sleep(self.period_s)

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

    def _no_expiry_error(self) -> str:
        return (
            f"{self._name}: the card's watchdog did not expire within"
            f" {self.card.watchdog_s + EXPIRY_MARGIN_S:g} s of the last reload: the outputs may"
            " still be live; switch the amplifier off now, and check the card"
        )

    # --- the Driver interface ----------------------------------------------------------------

    def read(self) -> Measurement:
        """The newest sample of the card's encoder task (blocks until the card has taken one).

        A sample whose successor is already in the task's buffer is read past: the loop fell
        behind the card, and acting on an old measurement would be acting late twice.
        """
        board = self._require_board()
        if not self._started:
            self.start()
        now, clock = self._host_clock, self._clock
        while True:
            self._read_sample(board)
            age = clock.age(self._samples, now())
            t = self._samples * self.period_s
            self._samples += 1
            pitch, yaw = self.calibration.angles(int(self._counts[0]), int(self._counts[1]))
            pitch_rate, yaw_rate = self._velocity.update(pitch, yaw)  # every sample, also stale
            if not clock.newer_waiting(age):
                break
            self.stale_samples += 1
        self.sample_age_s = age
        return Measurement(t, pitch, yaw, pitch_rate, yaw_rate)

    def _read_sample(self, board: Any) -> None:
        """The next sample's counts into ``_counts`` (blocks until the card has taken it)."""
        try:
            got = board.task_read_encoder(self._task, 1, self._counts)
        except self._hil.HILError as exc:
            if self._expired():
                raise self._expired_error() from None
            raise DriverError(
                f"{self._name}: reading the encoders failed: {self._message(exc)}"
                " (if the task buffer overflowed, the host fell behind the card's sampling)"
            ) from None
        if got < 1:
            raise DriverError(f"{self._name}: the encoder task stopped delivering samples")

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
                self._zero = True  # the card holds its 0 V expiration state
                raise self._expired_error()
            self._reloads += 1
        self._volts[0] = applied[0] / self._gains[0]
        self._volts[1] = applied[1] / self._gains[1]
        self._zero = False  # until the card confirms: a failed write may have half-happened
        try:
            board.write_analog(self._ao_channels, 2, self._volts)
        except hil.HILError as exc:
            if self._expired():
                self._zero = True
                raise self._expired_error() from None
            raise DriverError(
                f"{self._name}: writing the motor voltages failed: {self._message(exc)}"
            ) from None
        self._zero = applied == (0.0, 0.0)
        self.applied = applied
        return applied

    def end(self, how: str) -> None:
        """The run is over: 0 V (:meth:`safe`); the card keeps no log to tell."""
        self.safe()

    def safe(self) -> None:
        """Bring both motors to 0 V: written, or else by the card's own watchdog.

        Silent if the card is already gone (closed or unplugged: nothing left to command) or in
        watchdog mode (the card holds its outputs at the 0 V expiration state). If writing 0 V
        fails, the amplifier is disabled where it can be, the watchdog is left to expire (no
        reload; :meth:`await_expiry`) and a :class:`DriverError` says so in one line: that the
        card zeroed the outputs by its watchdog, or, if it did not expire, to switch the
        amplifier off. The watchdog keeps running after a successful 0 V: a driver left idle for
        longer than the timeout puts the card in watchdog mode (still 0 V), so use one driver
        per run and :meth:`close` it.
        """
        if self._board is None:
            return
        try:
            self._board.write_analog(self._ao_channels, 2, self._zero_volts)
        except self._hil.HILError as exc:
            if self._board_gone():
                return
            if self._expired():
                self._zero = True
                return
            failed = f"{self._name}: writing 0 V failed: {self._message(exc)}"
            if not self._watchdog_running:
                raise DriverError(f"{failed}; switch the amplifier off") from None
            errors: list[str] = []
            if self._enabled:
                self._disable_amplifier(self._attempter(errors, False))
            failed = "; then ".join([failed, *errors])  # a disable that failed too is said
            if not self.await_expiry():
                raise DriverError(f"{failed}; then {self._no_expiry_error()}") from None
            raise DriverError(
                f"{failed}; the card zeroed the outputs by its watchdog instead (expired"
                f" {self.card.watchdog_s * 1e3:.0f} ms after the last reload, to its 0 V"
                " expiration state); check the card and its USB link before the next run"
            ) from None
        self._zero = True
        self.applied = (0.0, 0.0)

    def close(self) -> None:
        """0 V, stop and delete the task, stop and clear the watchdog, close the card.

        Idempotent. Everything is released even if a step fails (the watchdog stopped only
        once the outputs are 0 V: :meth:`_disarm`); the failures are then raised as one
        :class:`DriverError` line.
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
            raise DriverError("; then ".join(errors))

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
            "stale_samples": self.stale_samples,
            "watchdog_reloads": self._reloads,
            "watchdog_timeout_s": self.card.watchdog_s,
            "digital_expiry": self.digital_expiry.value,
        }

    def __enter__(self) -> QuanserHILDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
