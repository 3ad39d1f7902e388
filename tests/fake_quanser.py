"""A FAKE of Quanser's ``quanser.hardware`` Python package, for tests only.

This is not Quanser software and talks to no hardware. It mimics the part of the HIL API that
:class:`drivers.quanser.QuanserHILDriver` uses, with the signatures, argument order, buffer
types and watchdog semantics documented by Quanser, and a simulated 2-DOF helicopter behind a
simulated card, so that the driver can be tested without the SDK or a rig.

What it follows, and where from (Quanser's own text, not the driver; the sources are listed in
``drivers/quanser.py``'s docstring as [hil.py], [enumerations], [QUARC C], [setup_heli_2d]):

* ``HIL(card_type=None, card_identifier="0")`` opens the card when given a type;
  ``open``, ``close``, ``is_valid``; ``HIL.INFINITE = 0x7fffffff`` [hil.py]; ``Clock``,
  ``DigitalState`` (TRISTATE = 2), ``EncoderQuadratureMode`` (X4 = 4), ``IntegerProperty``
  (NUMBER_OF_ANALOG_OUTPUTS = 20, NUMBER_OF_DIGITAL_OUTPUTS = 22), ``MAX_STRING_LENGTH`` and
  ``HILError(error_code)`` with ``get_error_message(locale=None, buffer_size=-1)``.
* Configuration: ``set_card_specific_options(options, size)``,
  ``get_integer_property(properties, num_properties, buffer)``,
  ``set_analog_output_ranges(channels, num_channels, minima, maxima)``,
  ``set_digital_directions(input_channels, num_inputs, output_channels, num_outputs)``,
  ``set_encoder_quadrature_mode(channels, num_channels, modes)``,
  ``set_encoder_counts(channels, num_channels, counts)``.
* Immediate I/O: ``read_encoder``, ``write_analog``, ``write_digital`` (``t_boolean`` = int8).
* Tasks: ``task_create_encoder_reader(samples_in_buffer, channels, num_channels)``,
  ``task_start(task, clock, frequency, num_samples)``, ``task_stop``, ``task_delete``,
  ``task_read_encoder(task, num_samples, buffer)`` blocking until the samples are there (0 once
  the task is stopped or done; a buffer-overflow error when the host did not read in time).
* Watchdog [hil.py], [enumerations]: ``watchdog_set_analog_expiration_state`` and
  ``watchdog_set_digital_expiration_state`` before ``watchdog_start(timeout)``. On a
  **Q8-series** card the analog states may only be 0 V (error 601) and the digital ones only
  tristate (602), and if any expiration state is set, **all** analog and digital outputs must
  have one, else ``watchdog_start`` fails with error 614 (``Q8_SERIES_EXPIRATIONS_NOT_CONFIGURED``);
  with none set, expiry does not reconfigure the outputs. ``watchdog_reload()`` returns False
  once expired; ``watchdog_stop()`` does not clear an expiry; ``watchdog_clear()`` does. Once
  expired the card is in watchdog mode: its I/O (writes, immediate reads and task reads)
  **fails with an error** until ``watchdog_clear()`` ([hil.py]: the watchdog "prevents further
  access to the hardware"; Quanser's C docs: "further I/O is not allowed until the watchdog
  mode is cleared", the write "will not succeed"). ``watchdog_clear()`` restores the digital
  directions as they were ([hil.py]), not the values: the analog outputs keep the expiry's 0 V.
* Cards (:data:`CARDS`): ``q8_usb`` and ``q8`` follow the Q8-series rule above (whether the
  Q8-USB does is not in Quanser's public text: the fake takes the stricter reading);
  ``q2_usb`` takes LOW digital expiration states (Quanser's Q2-USB models set them);
  ``qpid_e`` takes any state. A digital line that is an input or tristated floats **high**
  (Quanser's Q8 page: its digital lines power up as inputs "pulled high"; assumed of every
  card, the worst case): an amplifier whose enable input it drives stays enabled.

The error codes are Quanser's where its enumerations name the case (108 board not found, 111
buffer overflow, 599, 601, 602, 614, as negative results); the others are the fake's own.

Where this fake is stricter than the real wrapper (on purpose, to catch driver bugs): the real
wrapper hands arrays to C through ``cffi.from_buffer``, which reinterprets raw bytes without
looking at the dtype. Here every array must be a 1-D, C-contiguous numpy array of exactly the
documented type (channels ``uint32``, counts / enums / properties ``int32``, volts ``float64``,
digital values ``int8``), else ``TypeError``; too short a buffer, a bad channel, non-finite or
out-of-range volts are a ``HILError``.

**The card's clock is its own.** By default (``clock="wall"``) card time is wall time since the
card was created: ``task_read_encoder`` sleeps until the sample is due, and a host that spends
longer than the watchdog timeout between writes finds its card expired, as on a real card.
``clock="manual"`` makes tests deterministic: card time then passes only when the host blocks
in ``task_read_encoder`` (to the next sample) or a test calls :meth:`FakeCard.advance`.

**The rig behind the card** ([setup_heli_2d], not the driver's calibration): pitch counts are
``(θ − θ_rest) / K_EC_P`` with ``K_EC_P = −2π/(4·1024)`` (the nose rising makes the counts
fall), yaw counts ``φ / K_EC_Y`` with ``K_EC_Y = +2π/(8·1024)``; ``encoder_signs`` flips a
miswired encoder. Each amplifier has its own gain (``amplifier_gains``: motor volts per DAC
volt; VoltPAQ 3 / 3, UPM cables 5 / 3) and ``motor_signs`` flips a motor wired backwards; an
``amp_enable_channel`` makes the amplifier output 0 V unless that digital output is high. The
plant is :func:`heli_service.core.model.rk4_step` with the mechanical stop at rest, and
``hand`` holds the body where a script says (an operator moving it during the rig check).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from heli_service.core.model import HeliParams, rk4_step

# --- error codes: Quanser's where its enumerations name the case, negated as HIL returns them

ERR_BOARD_NOT_FOUND = -108  #: Quanser ErrorCode.BOARD_NOT_FOUND
ERR_BUFFER_OVERFLOW = -111  #: Quanser ErrorCode.BUFFER_OVERFLOW
ERR_WATCHDOG_CLEAR = -599  #: Quanser ErrorCode.HIL_WATCHDOG_CLEAR (not supported)
ERR_ANALOG_EXPIRATION_NOT_ZERO = -601  #: Quanser ErrorCode.ANALOG_EXPIRATION_STATE_NOT_ZERO
ERR_DIGITAL_EXPIRATION_NOT_TRISTATE = -602  #: Quanser DIGITAL_EXPIRATION_STATE_NOT_TRISTATE
ERR_Q8_SERIES_EXPIRATIONS = -614  #: Quanser Q8_SERIES_EXPIRATIONS_NOT_CONFIGURED
# the fake's own (Quanser's numbers for these were not looked up)
ERR_INVALID_CARD_HANDLE = -1001
ERR_CARD_IN_USE = -1003
ERR_INVALID_ARGUMENT = -1004
ERR_INVALID_CHANNEL = -1005
ERR_BUFFER_TOO_SMALL = -1006
ERR_INVALID_TASK_HANDLE = -1007
ERR_WATCHDOG_EXPIRED = -1009
ERR_WATCHDOG_NOT_STARTED = -1010
ERR_OUT_OF_RANGE = -1011
ERR_TASK_RUNNING = -1012
ERR_INVALID_OPTION = -1013
ERR_TRANSFER_FAILED = -1014  #: for injected faults: a USB transfer to the card failed

_MESSAGES = {
    ERR_BOARD_NOT_FOUND: "The specified card could not be found.",
    ERR_BUFFER_OVERFLOW: "The task buffer overflowed: samples were not read in time.",
    ERR_WATCHDOG_CLEAR: "The hil_watchdog_clear function is not supported by this card.",
    ERR_ANALOG_EXPIRATION_NOT_ZERO: "This board only supports resetting the analog outputs to zero.",
    ERR_DIGITAL_EXPIRATION_NOT_TRISTATE: "This board only supports tristating the digital outputs.",
    ERR_Q8_SERIES_EXPIRATIONS: (
        "Some of the analog or digital output expiration states have not been configured."
        " The Q8-series of boards requires that all analog and digital output channels be"
        " configured to be reset on watchdog expiration."
    ),
    ERR_INVALID_CARD_HANDLE: "Invalid card handle. The card is not open.",
    ERR_CARD_IN_USE: "The card is already in use by another application.",
    ERR_INVALID_ARGUMENT: "An invalid argument was passed.",
    ERR_INVALID_CHANNEL: "A channel number is out of range for this card.",
    ERR_BUFFER_TOO_SMALL: "The buffer is too small for the number of channels and samples.",
    ERR_INVALID_TASK_HANDLE: "Invalid task handle.",
    ERR_WATCHDOG_EXPIRED: "The watchdog timer has expired; clear it to access the outputs.",
    ERR_WATCHDOG_NOT_STARTED: "The watchdog timer has not been started.",
    ERR_OUT_OF_RANGE: "A value is outside the range of the output.",
    ERR_TASK_RUNNING: "The task is already running.",
    ERR_INVALID_OPTION: "An unknown card-specific option was given.",
    ERR_TRANSFER_FAILED: "A transfer to the card failed.",
}


class HILError(Exception):
    """Like ``quanser.hardware.HILError``: carries a negative Quanser-style error code."""

    def __init__(self, error_code: int) -> None:
        super().__init__(error_code)
        self.error_code = error_code

    def get_error_message(self, locale: str | None = None, buffer_size: int = -1) -> str:
        return _MESSAGES.get(self.error_code, f"Unknown error {self.error_code}.")


class Clock:
    """Like ``quanser.hardware.Clock`` (plain int constants, as in Quanser's module)."""

    SYSTEM_CLOCK_4 = -4
    SYSTEM_CLOCK_3 = -3
    SYSTEM_CLOCK_2 = -2
    SYSTEM_CLOCK_1 = -1
    HARDWARE_CLOCK_0 = 0
    HARDWARE_CLOCK_1 = 1
    HARDWARE_CLOCK_2 = 2
    HARDWARE_CLOCK_3 = 3


class DigitalState:
    """Like ``quanser.hardware.DigitalState``."""

    LOW = 0
    HIGH = 1
    TRISTATE = 2
    NO_CHANGE = 3


class EncoderQuadratureMode:
    """Like ``quanser.hardware.EncoderQuadratureMode``."""

    NONE = 0
    X1 = 1
    X2 = 2
    X4 = 4


class IntegerProperty:
    """Like ``quanser.hardware.IntegerProperty`` (the channel counts)."""

    NUMBER_OF_ANALOG_INPUTS = 16
    NUMBER_OF_ENCODER_INPUTS = 17
    NUMBER_OF_DIGITAL_INPUTS = 18
    NUMBER_OF_ANALOG_OUTPUTS = 20
    NUMBER_OF_PWM_OUTPUTS = 21
    NUMBER_OF_DIGITAL_OUTPUTS = 22


MAX_STRING_LENGTH = 2147483647

#: channels per card type (encoders, analog outputs, digital outputs), DAC range [V], and the
#: card-specific options it accepts (the fake refuses others)
CARDS: dict[str, tuple[int, int, int, float, frozenset[str]]] = {
    "q8_usb": (8, 8, 8, 10.0, frozenset({"update_rate", "decimation"})),
    "q8": (8, 8, 32, 10.0, frozenset()),
    "q2_usb": (2, 2, 8, 10.0, frozenset({"d0", "d1", "led", "update_rate", "decimation"})),
    # QPID-e: 8 encoders and analog outputs as Quanser's models configure them; 8 digital
    # outputs and no named options are the fake's own (not looked up)
    "qpid_e": (8, 8, 8, 10.0, frozenset()),
}
Q8_SERIES = frozenset({"q8", "q8_usb"})
INFINITE = 0x7FFFFFFF  #: [hil.py] ``HIL.INFINITE``

#: [setup_heli_2d]: encoder resolutions with Quanser's signs [rad/count]
K_EC_P = -2.0 * math.pi / (4 * 1024)
K_EC_Y = 2.0 * math.pi / (8 * 1024)
#: the rest position of the simulated rig (on its stop) [rad]: −40.5° as in one copy of the
#: setup script (other rigs rest at −30° or −47°; pass ``rest_pitch_rad``)
REST_PITCH_RAD = math.radians(-40.5)


def _array(value: Any, dtype: type, name: str, min_len: int, writable: bool = False) -> np.ndarray:
    """The documented buffer type, exactly (the fake's strict form of ``ffi.from_buffer``)."""
    if not isinstance(value, np.ndarray):
        raise TypeError(
            f"{name} must be a numpy array of {np.dtype(dtype).name}, got {type(value)}"
        )
    if value.dtype != np.dtype(dtype):
        raise TypeError(f"{name} must have dtype {np.dtype(dtype).name}, got {value.dtype}")
    if value.ndim != 1 or not value.flags.c_contiguous:
        raise TypeError(f"{name} must be a 1-D C-contiguous array")
    if writable and not value.flags.writeable:
        raise TypeError(f"{name} must be writable")
    if len(value) < min_len:
        raise HILError(ERR_BUFFER_TOO_SMALL)
    return value


def _count(value: Any, name: str, lo: int = 1, hi: int = 2**32 - 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an int, got {type(value)}")
    if not lo <= int(value) <= hi:
        raise HILError(ERR_INVALID_ARGUMENT)
    return int(value)


@dataclass(eq=False)
class _Task:
    """An encoder reader task on the card."""

    channels: tuple[int, ...]
    samples_in_buffer: int
    running: bool = False
    deleted: bool = False
    clock: int | None = None
    frequency: float = 0.0
    num_samples: int = 0
    start_s: float = 0.0
    next_k: int = 0  #: index of the next sample the hardware will take
    buffer: deque = field(default_factory=deque)
    overflowed: bool = False

    def sample_time(self, k: int) -> float:
        return self.start_s + k / self.frequency

    @property
    def done(self) -> bool:
        return self.next_k >= self.num_samples


#: where a hand holds the body at a card time [s]: (pitch, yaw) [rad], None for an axis left
#: free, or None for no hand on it
Hand = Callable[[float], tuple[float | None, float | None] | None]


class FakeCard:
    """The state of one simulated card and the helicopter wired to it.

    Wiring: encoder ``encoder_channels[0]`` / analog output ``analog_channels[0]`` are the
    pitch axis, index 1 the yaw axis (the 2-DOF helicopter's usual connections).
    """

    def __init__(
        self,
        card_type: str = "q8_usb",
        card_id: str = "0",
        *,
        params: HeliParams | None = None,
        rest_pitch_rad: float = REST_PITCH_RAD,
        x0: tuple[float, float, float, float] | None = None,
        encoder_channels: tuple[int, int] = (0, 1),
        analog_channels: tuple[int, int] = (0, 1),
        amplifier_gains: tuple[float, float] = (3.0, 3.0),
        encoder_signs: tuple[int, int] = (1, 1),
        motor_signs: tuple[int, int] = (1, 1),
        amp_enable_channel: int | None = None,
        power_on_counts: tuple[int, int] = (1234, -567),
        mechanical_stop: bool = True,
        hand: Hand | None = None,
        clock: str = "wall",
        clock_ppm: float = 0.0,
        max_step_s: float = 1e-3,
    ) -> None:
        if card_type not in CARDS:
            raise ValueError(f"unknown fake card type {card_type!r}")
        if clock not in ("wall", "manual"):
            raise ValueError("clock must be 'wall' or 'manual'")
        self.card_type = card_type
        self.card_id = card_id
        self.n_encoders, self.n_analog, self.n_digital, self.dac_range_v, self.options = CARDS[
            card_type
        ]
        self.q8_series = card_type in Q8_SERIES
        self.params = params or HeliParams()
        self.rest_pitch_rad = rest_pitch_rad
        self.state = tuple(float(v) for v in (x0 or (rest_pitch_rad, 0.0, 0.0, 0.0)))
        self.encoder_channels = encoder_channels
        self.analog_channels = analog_channels
        self.amplifier_gains = amplifier_gains
        self.encoder_signs = encoder_signs
        self.motor_signs = motor_signs
        self.amp_enable_channel = amp_enable_channel
        self.mechanical_stop = mechanical_stop
        self.hand = hand
        self.clock = clock
        #: how far the card's crystal is off the host's [ppm]: +100 runs 100 µs per second
        #: fast (its samples come early by the host's clock), −100 slow
        self.rate = 1.0 + clock_ppm * 1e-6
        self.max_step_s = max_step_s
        self._wall_t0 = time.monotonic()
        self._offset_s = 0.0  #: card time added by advance() in wall-clock mode
        self.time_s = 0.0  #: the card's clock [s], up to date after each API call
        self.outputs = np.zeros(self.n_analog)  #: DAC volts per analog output channel
        #: digital outputs: 0 low, 1 high, None tristate (an input, or expired)
        self.digital: list[int | None] = [None] * self.n_digital
        self.digital_outputs: set[int] = set()  #: channels set_digital_directions made outputs
        self.analog_ranges: dict[int, tuple[float, float]] = {}
        self.quadrature: dict[int, int] = {}
        self.card_options: list[str] = []
        physical = self._physical_counts()
        self._encoder_offset = np.zeros(self.n_encoders, dtype=np.int64)
        for axis, ch in enumerate(encoder_channels):
            self._encoder_offset[ch] = power_on_counts[axis] - physical[axis]
        # watchdog
        self.analog_expiration: dict[int, float] = {}
        self.digital_expiration: dict[int, int] = {}
        self.watchdog_timeout_s: float | None = None
        self.watchdog_running = False
        self.watchdog_expired = False
        self.watchdog_expired_at: float | None = None
        self._last_reload_s = 0.0
        self.reload_times: list[float] = []  #: card time of each successful reload
        # bookkeeping for assertions
        self.tasks: list[_Task] = []
        self.is_open = False
        self.open_count = 0
        self.open_times: list[float] = []  #: card time of each open
        self.closed_with_tasks = False
        self.closed_with_watchdog_running = False
        self.refused_io = 0  #: reads and writes refused in watchdog mode
        self.calls: list[tuple[str, dict[str, Any]]] = []  #: every API call, in order
        #: (card time [s], pitch motor [V], yaw motor [V]) every time the outputs change
        self.applied: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)]

    # --- the simulated rig --------------------------------------------------------------------

    def _physical_counts(self) -> tuple[int, int]:
        """What the encoders count from the body's pose ([setup_heli_2d]'s K_EC_P, K_EC_Y)."""
        pitch, yaw = self.state[0], self.state[1]
        return (
            round(self.encoder_signs[0] * (pitch - self.rest_pitch_rad) / K_EC_P),
            round(self.encoder_signs[1] * yaw / K_EC_Y),
        )

    def counts(self, channel: int) -> int:
        """What the counter of encoder ``channel`` shows now."""
        physical = self._physical_counts()
        if channel in self.encoder_channels:
            value = physical[self.encoder_channels.index(channel)]
        else:
            value = 0
        return int(value + self._encoder_offset[channel])

    @property
    def amplifier_enabled(self) -> bool:
        """The amplifier's enable input is high: driven HIGH, or floating high (an input or
        tristated line, "pulled high"); only a line driven LOW disables it."""
        ch = self.amp_enable_channel
        return ch is None or self.digital[ch] != 0

    @property
    def motor_volts(self) -> tuple[float, float]:
        """Voltages at the pitch and yaw motors [V] (sign × amplifier gain × DAC volts)."""
        if not self.amplifier_enabled:
            return (0.0, 0.0)
        return tuple(  # type: ignore[return-value]
            self.motor_signs[i] * self.amplifier_gains[i] * float(self.outputs[ch])
            for i, ch in enumerate(self.analog_channels)
        )

    def _log_outputs(self) -> None:
        volts = self.motor_volts
        if self.applied[-1][1:] != volts:
            self.applied.append((self.time_s, *volts))

    def _integrate(self, t0: float, dt: float) -> None:
        v_p, v_y = self.motor_volts
        n = max(1, math.ceil(dt / self.max_step_s - 1e-9))
        h = dt / n
        state = self.state
        for i in range(n):
            held = self.hand(t0 + (i + 1) * h) if self.hand is not None else None
            state = rk4_step(self.params, state, v_p, v_y, h)
            if held is not None:
                pitch, yaw = held
                state = (
                    state[0] if pitch is None else pitch,
                    state[1] if yaw is None else yaw,
                    state[2] if pitch is None else (pitch - self.state[0]) / h,
                    state[3] if yaw is None else (yaw - self.state[1]) / h,
                )
            if self.mechanical_stop and state[0] < self.rest_pitch_rad:
                state = (self.rest_pitch_rad, state[1], max(0.0, state[2]), state[3])
            self.state = state

    # --- the card's clock ----------------------------------------------------------------------

    def _running_tasks(self) -> list[_Task]:
        return [t for t in self.tasks if t.running and not t.done]

    def _expire(self) -> None:
        self.watchdog_expired = True
        self.watchdog_expired_at = self.time_s
        self.calls.append(("watchdog_expired", {"time_s": self.time_s}))
        # [hil.py]: with no expiration states a Q8-series card does not reconfigure its outputs
        for ch, volts in self.analog_expiration.items():
            self.outputs[ch] = volts
        for ch, state in self.digital_expiration.items():
            if state == DigitalState.TRISTATE:
                self.digital[ch] = None
            elif state in (DigitalState.LOW, DigitalState.HIGH):
                self.digital[ch] = state
        self._log_outputs()

    def _on_time(self) -> None:
        """Events due at the current card time: watchdog expiry, then task samples."""
        eps = 1e-12
        if (
            self.watchdog_running
            and not self.watchdog_expired
            and self.watchdog_timeout_s is not None
            and self.time_s >= self._last_reload_s + self.watchdog_timeout_s - eps
        ):
            self._expire()
        for task in self._running_tasks():
            while not task.done and task.sample_time(task.next_k) <= self.time_s + eps:
                task.buffer.append([self.counts(ch) for ch in task.channels])
                task.next_k += 1
                if len(task.buffer) > task.samples_in_buffer:
                    task.buffer.popleft()
                    task.overflowed = True

    def _advance_to(self, t_target: float) -> None:
        self._on_time()
        while self.time_s < t_target - 1e-12:
            t_next = min(t_target, self.time_s + self.max_step_s)
            if self.watchdog_running and not self.watchdog_expired and self.watchdog_timeout_s:
                t_next = min(t_next, self._last_reload_s + self.watchdog_timeout_s)
            for task in self._running_tasks():
                t_next = min(t_next, task.sample_time(task.next_k))
            t_next = max(t_next, self.time_s)
            self._integrate(self.time_s, t_next - self.time_s)
            self.time_s = t_next
            self._on_time()

    def now(self) -> float:
        """The card's clock now [s]: wall time since creation (plus advance()), or manual."""
        if self.clock == "wall":
            return (time.monotonic() - self._wall_t0) * self.rate + self._offset_s
        return self.time_s

    def sync(self) -> None:
        """Bring the simulation up to the card's clock (every API call does, first)."""
        self._advance_to(max(self.time_s, self.now()))

    def wait_until(self, t: float) -> None:
        """Block the host until card time ``t`` [s] (a blocking task read)."""
        if self.clock == "wall":
            delay = (t - self.now()) / self.rate  # card seconds to the host's
            if delay > 0:
                time.sleep(delay)
            self.sync()
        else:
            self._advance_to(t)

    def advance(self, seconds: float) -> None:
        """Let ``seconds`` of card time pass with the host doing nothing (a stalled host)."""
        self._offset_s += seconds if self.clock == "wall" else 0.0
        self._advance_to(self.time_s + seconds)

    # --- assertions helpers ----------------------------------------------------------------------

    def call_names(self) -> list[str]:
        return [name for name, _ in self.calls]

    def max_reload_gap_s(self) -> float:
        """Longest card time between consecutive watchdog reloads [s]."""
        times = self.reload_times
        return max((b - a for a, b in zip(times, times[1:], strict=False)), default=0.0)


class FakeQuanserHardware:
    """Stands in for the ``quanser.hardware`` module: pass it as ``hil_module``.

    ``HIL``, ``HILError``, ``Clock``, ``DigitalState``, ``EncoderQuadratureMode``,
    ``IntegerProperty`` and ``MAX_STRING_LENGTH`` are attributes as in Quanser's module;
    ``card`` is the one simulated card (``card_type``/``card_id``) for assertions. Any other
    card type or id fails to open with a ``HILError`` (board not found).
    """

    HILError = HILError
    Clock = Clock
    DigitalState = DigitalState
    EncoderQuadratureMode = EncoderQuadratureMode
    IntegerProperty = IntegerProperty
    MAX_STRING_LENGTH = MAX_STRING_LENGTH

    def __init__(self, card_type: str = "q8_usb", card_id: str = "0", **card_options: Any):
        self.card = FakeCard(card_type, card_id, **card_options)
        self.HIL = _make_hil_class(self)

    @property
    def host_clock(self) -> Callable[[], float]:
        """The host's clock that goes with this card (the driver's ``host_clock``): the host's
        own beside a wall-clock card; the card's own beside a manual one, whose time passes
        only while the host waits in a read (a host that computes in no time)."""
        return time.perf_counter if self.card.clock == "wall" else self.card.now


def _make_hil_class(hardware: FakeQuanserHardware) -> type:
    class HIL:
        """Like ``quanser.hardware.HIL`` (one open card per object)."""

        INFINITE = INFINITE

        def __init__(self, card_type: str | None = None, card_identifier: str = "0"):
            self._card: FakeCard | None = None
            if card_type is not None:
                self.open(card_type, card_identifier)

        # -- configuration ------------------------------------------------------------------

        def _log(self, name: str, **args: Any) -> None:
            if self._card is not None:
                self._card.calls.append((name, args))

        def _require(self) -> FakeCard:
            card = self._card
            if card is None or not card.is_open:
                raise HILError(ERR_INVALID_CARD_HANDLE)
            card.sync()
            return card

        def open(self, card_type: str, card_identifier: str = "0") -> None:
            self.close()
            if not isinstance(card_type, str) or not isinstance(card_identifier, str):
                raise TypeError("card_type and card_identifier must be str")
            card = hardware.card
            if card_type != card.card_type or card_identifier != card.card_id:
                raise HILError(ERR_BOARD_NOT_FOUND)
            if card.is_open:
                raise HILError(ERR_CARD_IN_USE)
            card.is_open = True
            card.open_count += 1
            card.open_times.append(card.time_s)
            self._card = card
            self._log("open", card_type=card_type, card_identifier=card_identifier)

        def close(self) -> None:
            card = self._card
            if card is None:
                return
            self._log("close")
            if any(not t.deleted for t in card.tasks):
                card.closed_with_tasks = True
                for t in card.tasks:
                    t.running, t.deleted = False, True
            if card.watchdog_running:
                card.closed_with_watchdog_running = True
            card.is_open = False
            self._card = None

        def is_valid(self) -> bool:
            return self._card is not None and self._card.is_open

        def _channels(self, channels: Any, num_channels: Any, limit: int, lo: int = 1) -> list[int]:
            n = _count(num_channels, "num_channels", lo)
            chans = _array(channels, np.uint32, "channels", n)
            out = [int(c) for c in chans[:n]]
            if any(c >= limit for c in out) or len(set(out)) != n:
                raise HILError(ERR_INVALID_CHANNEL)
            return out

        def set_card_specific_options(self, options: Any, size: Any) -> None:
            card = self._require()
            if not isinstance(options, str):
                raise TypeError("options must be a str")
            _count(size, "size")
            self._log("set_card_specific_options", options=options, size=int(size))
            text = options[: int(size)].rstrip("\0")
            names = {item.split("=", 1)[0] for item in text.replace(",", ";").split(";") if item}
            if not names <= card.options:
                raise HILError(ERR_INVALID_OPTION)
            card.card_options.append(text)

        def get_integer_property(self, properties: Any, num_properties: Any, buffer: Any) -> None:
            card = self._require()
            n = _count(num_properties, "num_properties")
            props = _array(properties, np.int32, "properties", n)
            out = _array(buffer, np.int32, "buffer", n, writable=True)
            table = {
                IntegerProperty.NUMBER_OF_ENCODER_INPUTS: card.n_encoders,
                IntegerProperty.NUMBER_OF_ANALOG_OUTPUTS: card.n_analog,
                IntegerProperty.NUMBER_OF_DIGITAL_OUTPUTS: card.n_digital,
            }
            self._log("get_integer_property", properties=props[:n].tolist())
            for i in range(n):
                if int(props[i]) not in table:
                    raise HILError(ERR_INVALID_ARGUMENT)
                out[i] = table[int(props[i])]

        def set_analog_output_ranges(
            self, channels: Any, num_channels: Any, minima: Any, maxima: Any
        ) -> None:
            card = self._require()
            chans = self._channels(channels, num_channels, card.n_analog)
            lo = _array(minima, np.float64, "minima", len(chans))
            hi = _array(maxima, np.float64, "maxima", len(chans))
            self._log(
                "set_analog_output_ranges",
                channels=chans,
                minima=lo[: len(chans)].tolist(),
                maxima=hi[: len(chans)].tolist(),
            )
            for ch, a, b in zip(chans, lo, hi, strict=False):
                if not (-card.dac_range_v <= a < b <= card.dac_range_v):
                    raise HILError(ERR_OUT_OF_RANGE)
                card.analog_ranges[ch] = (float(a), float(b))

        def set_digital_directions(
            self, input_channels: Any, num_inputs: Any, output_channels: Any, num_outputs: Any
        ) -> None:
            card = self._require()
            ins = self._channels(input_channels, num_inputs, card.n_digital, lo=0)
            outs = self._channels(output_channels, num_outputs, card.n_digital, lo=0)
            self._log("set_digital_directions", inputs=ins, outputs=outs)
            for ch in ins:
                card.digital[ch] = None
                card.digital_outputs.discard(ch)
            for ch in outs:
                card.digital_outputs.add(ch)
                if card.digital[ch] is None:
                    card.digital[ch] = 0

        def set_encoder_quadrature_mode(self, channels: Any, num_channels: Any, modes: Any) -> None:
            card = self._require()
            chans = self._channels(channels, num_channels, card.n_encoders)
            values = _array(modes, np.int32, "modes", len(chans))
            self._log(
                "set_encoder_quadrature_mode", channels=chans, modes=values[: len(chans)].tolist()
            )
            for ch, mode in zip(chans, values, strict=False):
                if int(mode) not in (0, 1, 2, 4):
                    raise HILError(ERR_INVALID_ARGUMENT)
                card.quadrature[ch] = int(mode)

        def set_encoder_counts(self, channels: Any, num_channels: Any, counts: Any) -> None:
            card = self._require()
            chans = self._channels(channels, num_channels, card.n_encoders)
            values = _array(counts, np.int32, "counts", len(chans))
            self._log("set_encoder_counts", channels=chans, counts=values[: len(chans)].tolist())
            for ch, value in zip(chans, values, strict=False):
                card._encoder_offset[ch] += int(value) - card.counts(ch)

        # -- immediate I/O ------------------------------------------------------------------

        def read_encoder(self, channels: Any, num_channels: Any, buffer: Any) -> None:
            card = self._require()
            chans = self._channels(channels, num_channels, card.n_encoders)
            out = _array(buffer, np.int32, "buffer", len(chans), writable=True)
            self._log("read_encoder", channels=chans)
            self._refuse_if_expired(card)
            out[: len(chans)] = [card.counts(ch) for ch in chans]

        def _refuse_if_expired(self, card: FakeCard) -> None:
            if card.watchdog_expired:  # "further I/O is not allowed" (Quanser's C docs)
                card.refused_io += 1
                raise HILError(ERR_WATCHDOG_EXPIRED)

        def write_analog(self, channels: Any, num_channels: Any, buffer: Any) -> None:
            card = self._require()
            chans = self._channels(channels, num_channels, card.n_analog)
            volts = _array(buffer, np.float64, "buffer", len(chans))[: len(chans)]
            self._log("write_analog", channels=chans, volts=volts.tolist())
            for ch, v in zip(chans, volts, strict=False):
                lo, hi = card.analog_ranges.get(ch, (-card.dac_range_v, card.dac_range_v))
                if not (math.isfinite(v) and lo <= v <= hi):
                    raise HILError(ERR_OUT_OF_RANGE)
            self._refuse_if_expired(card)
            for ch, v in zip(chans, volts, strict=False):
                card.outputs[ch] = float(v)
            card._log_outputs()

        def write_digital(self, channels: Any, num_channels: Any, buffer: Any) -> None:
            card = self._require()
            chans = self._channels(channels, num_channels, card.n_digital)
            bits = _array(buffer, np.int8, "buffer", len(chans))[: len(chans)]
            self._log("write_digital", channels=chans, values=bits.tolist())
            self._refuse_if_expired(card)
            for ch, b in zip(chans, bits, strict=False):
                if card.digital[ch] is None:
                    raise HILError(ERR_INVALID_CHANNEL)  # not configured as an output
                card.digital[ch] = 1 if b else 0
            card._log_outputs()

        # -- tasks ----------------------------------------------------------------------------

        def _task(self, task: Any) -> _Task:
            card = self._require()
            if not isinstance(task, _Task) or task not in card.tasks or task.deleted:
                raise HILError(ERR_INVALID_TASK_HANDLE)
            return task

        def task_create_encoder_reader(
            self, samples_in_buffer: Any, channels: Any, num_channels: Any
        ) -> _Task:
            card = self._require()
            size = _count(samples_in_buffer, "samples_in_buffer")
            chans = self._channels(channels, num_channels, card.n_encoders)
            self._log("task_create_encoder_reader", samples_in_buffer=size, channels=chans)
            task = _Task(tuple(chans), size)
            card.tasks.append(task)
            return task

        def task_start(self, task: Any, clock: Any, frequency: Any, num_samples: Any) -> None:
            t = self._task(task)
            card = self._require()
            if t.running:
                raise HILError(ERR_TASK_RUNNING)
            clk = _count(clock, "clock", -4, 19)
            if not isinstance(frequency, int | float) or not (0 < frequency < 1e6):
                raise HILError(ERR_INVALID_ARGUMENT)
            n = _count(num_samples, "num_samples", 1, INFINITE)
            self._log("task_start", clock=clk, frequency=float(frequency), num_samples=n)
            t.clock, t.frequency, t.num_samples = clk, float(frequency), n
            t.start_s, t.next_k, t.running = card.time_s, 0, True
            t.buffer.clear()
            t.overflowed = False
            card._on_time()  # the first sample is taken at the start

        def task_read_encoder(self, task: Any, num_samples: Any, buffer: Any) -> int:
            t = self._task(task)
            card = self._require()
            n = _count(num_samples, "num_samples", 1, t.samples_in_buffer)
            out = _array(buffer, np.int32, "buffer", n * len(t.channels), writable=True)
            self._refuse_if_expired(card)
            if t.overflowed:
                t.overflowed = False
                raise HILError(ERR_BUFFER_OVERFLOW)
            # block until the hardware has taken the samples
            while len(t.buffer) < n and t.running and not t.done:
                card.wait_until(t.sample_time(t.next_k))
            got = min(n, len(t.buffer))
            first = t.next_k - len(t.buffer)  #: the index of the oldest sample in the buffer
            for i in range(got):
                sample = t.buffer.popleft()
                out[i * len(t.channels) : (i + 1) * len(t.channels)] = sample
            # for assertions: which samples were returned, and how many newer ones were waiting
            card.calls.append(
                (
                    "task_read_encoder",
                    {
                        "num_samples": n,
                        "time_s": card.time_s,
                        "first": first,
                        "waiting": len(t.buffer),
                    },
                )
            )
            return got

        def task_stop(self, task: Any) -> None:
            t = self._task(task)
            self._log("task_stop")
            t.running = False

        def task_delete(self, task: Any) -> None:
            t = self._task(task)
            self._log("task_delete")
            t.running, t.deleted = False, True

        # -- watchdog -------------------------------------------------------------------------

        def watchdog_set_analog_expiration_state(
            self, channels: Any, num_channels: Any, voltages: Any
        ) -> None:
            card = self._require()
            chans = self._channels(channels, num_channels, card.n_analog)
            volts = _array(voltages, np.float64, "voltages", len(chans))[: len(chans)]
            self._log("watchdog_set_analog_expiration_state", channels=chans, volts=volts.tolist())
            if np.any(np.abs(volts) > card.dac_range_v):
                raise HILError(ERR_OUT_OF_RANGE)
            if card.q8_series and np.any(volts != 0.0):
                raise HILError(ERR_ANALOG_EXPIRATION_NOT_ZERO)
            for ch, v in zip(chans, volts, strict=False):
                card.analog_expiration[ch] = float(v)

        def watchdog_set_digital_expiration_state(
            self, channels: Any, num_channels: Any, states: Any
        ) -> None:
            card = self._require()
            chans = self._channels(channels, num_channels, card.n_digital)
            values = _array(states, np.int32, "states", len(chans))[: len(chans)]
            self._log(
                "watchdog_set_digital_expiration_state", channels=chans, states=values.tolist()
            )
            if any(int(v) not in (0, 1, 2, 3) for v in values):
                raise HILError(ERR_INVALID_ARGUMENT)
            if card.q8_series and np.any(values != DigitalState.TRISTATE):
                raise HILError(ERR_DIGITAL_EXPIRATION_NOT_TRISTATE)
            for ch, v in zip(chans, values, strict=False):
                card.digital_expiration[ch] = int(v)

        def watchdog_start(self, timeout: Any) -> None:
            card = self._require()
            if not isinstance(timeout, int | float) or not timeout > 0:
                raise HILError(ERR_INVALID_ARGUMENT)
            self._log("watchdog_start", timeout=float(timeout))
            if card.q8_series and (card.analog_expiration or card.digital_expiration):
                if (
                    len(card.analog_expiration) < card.n_analog
                    or len(card.digital_expiration) < card.n_digital
                ):
                    raise HILError(ERR_Q8_SERIES_EXPIRATIONS)
            card.watchdog_timeout_s = float(timeout)
            card.watchdog_running = True
            card._last_reload_s = card.time_s

        def watchdog_reload(self) -> bool:
            card = self._require()
            if not card.watchdog_running:
                raise HILError(ERR_WATCHDOG_NOT_STARTED)
            if card.watchdog_expired:
                return False
            card._last_reload_s = card.time_s
            card.reload_times.append(card.time_s)
            return True

        def watchdog_is_expired(self) -> bool:
            card = self._require()
            return card.watchdog_expired

        def watchdog_stop(self) -> None:
            card = self._require()
            self._log("watchdog_stop")
            card.watchdog_running = False

        def watchdog_clear(self) -> None:
            card = self._require()
            self._log("watchdog_clear")
            if card.watchdog_expired:  # [hil.py]: digital directions reprogrammed as before
                for ch in card.digital_outputs:
                    if card.digital[ch] is None:
                        card.digital[ch] = 0
            card.watchdog_expired = False

    return HIL


def use_fake_sdk(monkeypatch: Any, make: Callable[[], FakeQuanserHardware]) -> None:
    """Make every Quanser driver the product opens (``heli run``, ``heli rig check``) open a
    fake from ``make()`` instead of Quanser's SDK, timed by the host clock that goes with it
    (:attr:`FakeQuanserHardware.host_clock`)."""
    import drivers.quanser

    real = drivers.quanser.QuanserHILDriver

    class OnFake(real):  # type: ignore[misc, valid-type]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            fake = make()
            super().__init__(*args, hil_module=fake, host_clock=fake.host_clock, **kwargs)

    monkeypatch.setattr(drivers.quanser, "QuanserHILDriver", OnFake)
