"""Run configuration: a TOML file plus command-line overrides, validated by pydantic.

Every section forbids unknown keys and every number is range-checked, so a typo or an
impossible value is a :class:`~heli_service.errors.ConfigError` that names the key.
Defaults reproduce the seed's simulation (§4); each is taken from the frozen dataclass or
the driver constant it configures, never restated here.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainSerializer,
    PlainValidator,
    ValidationError,
    field_validator,
    model_validator,
)

from drivers.base import RIG_PITCH_LIMIT_RAD, SerialLink, VoltageLimits
from drivers.calibration import (
    PITCH_COUNTS_PER_REV,
    PITCH_REST_DEG,
    VELOCITY_CUTOFF_HZ,
    YAW_COUNTS_PER_REV,
    EncoderCalibration,
)
from drivers.quanser import CARDS, QuanserCard
from drivers.sim import Realism, VelocitySource
from heli_service.core.baselines import LqrIParams, PidParams
from heli_service.core.controller import (
    Allocation,
    ClassicFunnel,
    ControllerParams,
    FunnelPolicy,
    Variant,
)
from heli_service.core.laws import LAW_NAME
from heli_service.core.metrics import DEFAULT_SETTLING_BAND_RAD
from heli_service.core.model import HeliParams
from heli_service.core.reference import Hold, Reference, Sine, Steps
from heli_service.errors import ConfigError
from heli_service.schema import DEFAULT_REALTIME_PRIORITY, PlantKind, is_realtime

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


def _law_name(value: object) -> Variant | str:
    """A built-in law's :class:`Variant`, or a plug-in's name as it is (found when a run
    builds its law: a recording of a law not installed here still reads)."""
    if isinstance(value, Variant):
        return value
    if not isinstance(value, str) or not LAW_NAME.match(value):
        raise ValueError(
            f"a law's name: {', '.join(Variant)} or an installed plug-in's (see `heli laws`)"
        )
    return Variant(value) if value in set(Variant) else value


#: a law's name in the config: built-in ones as :class:`Variant`
LawName = Annotated[Variant | str, PlainValidator(_law_name), PlainSerializer(str, return_type=str)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


_QUANSER = HeliParams()


class ModelParams(_Section):
    """Any of the helicopter parameters; missing ones take the Quanser defaults."""

    Jp: Positive = _QUANSER.Jp
    Jy: Positive = _QUANSER.Jy
    m: Positive = _QUANSER.m
    lcm: Positive = _QUANSER.lcm
    Kpp: Positive = _QUANSER.Kpp
    Kpy: NonNegative = _QUANSER.Kpy
    Kyp: NonNegative = _QUANSER.Kyp
    Kyy: Positive = _QUANSER.Kyy
    Dp: NonNegative = _QUANSER.Dp
    Dy: NonNegative = _QUANSER.Dy
    g: Positive = _QUANSER.g

    def build(self) -> HeliParams:
        return HeliParams(**self.model_dump())


class ModelScale(_Section):
    """``[plant.scale]``: factors on the true plant's parameters, mismatch in one number each
    (``m = 1.2``: 20 % heavier than ``[plant.params]`` says). 1 leaves a parameter alone."""

    Jp: Positive = 1.0
    Jy: Positive = 1.0
    m: Positive = 1.0
    lcm: Positive = 1.0
    Kpp: Positive = 1.0
    Kpy: Positive = 1.0
    Kyp: Positive = 1.0
    Kyy: Positive = 1.0
    Dp: Positive = 1.0
    Dy: Positive = 1.0
    g: Positive = 1.0


_REALISM = Realism()


class RealismConfig(_Section):
    """``[plant.realism]``: what makes the simulator as hard as the rig (DESIGN §3)."""

    quantize: bool = _REALISM.quantize
    velocity: VelocitySource = _REALISM.velocity
    velocity_cutoff_hz: Positive = _REALISM.velocity_cutoff_hz
    noise_std_rad: tuple[NonNegative, NonNegative] = _REALISM.noise_std_rad
    input_delay_samples: Annotated[int, Field(ge=0, le=1000)] = _REALISM.input_delay_samples
    motor_lag_s: NonNegative = _REALISM.motor_lag_s
    #: pitch rests on the rig's stop at −40.5° instead of falling
    mechanical_stop: bool = _REALISM.mechanical_stop

    def build(self, calibration: CalibrationConfig) -> Realism:
        """The simulator's realism; ``quantize`` rounds to ``calibration``'s counts per rev."""
        return Realism(
            **self.model_dump(),
            pitch_counts_per_rev=calibration.pitch_counts_per_rev,
            yaw_counts_per_rev=calibration.yaw_counts_per_rev,
        )


class LimitsConfig(_Section):
    """Voltage limits enforced by the driver [V]: ``[min, max]`` per axis. An axis left out
    takes the plant kind's own limit (:meth:`PlantConfig.voltage_limits`)."""

    pitch_v: tuple[Finite, Finite] | None = None  #: [min, max] of the pitch motor [V]
    yaw_v: tuple[Finite, Finite] | None = None  #: [min, max] of the yaw motor [V]

    @model_validator(mode="after")
    def _ordered(self) -> LimitsConfig:
        for name in ("pitch_v", "yaw_v"):
            given = getattr(self, name)
            if given is not None and not given[0] <= 0.0 <= given[1]:
                raise ValueError(
                    f"{name} must satisfy min <= 0 <= max, got [{given[0]}, {given[1]}]"
                )
        return self

    def build(self, default: VoltageLimits) -> VoltageLimits:
        """These limits, each axis left out taken from ``default`` (the plant kind's)."""
        pitch = self.pitch_v or (default.pitch_min, default.pitch_max)
        yaw = self.yaw_v or (default.yaw_min, default.yaw_max)
        return VoltageLimits(*pitch, *yaw)


_CAL = EncoderCalibration()


class CalibrationConfig(_Section):
    """Encoder calibration of the rig (hardware plants)."""

    pitch_counts_per_rev: Annotated[int, Field(ge=1)] = PITCH_COUNTS_PER_REV  #: encoder counts
    yaw_counts_per_rev: Annotated[int, Field(ge=1)] = YAW_COUNTS_PER_REV  #: encoder counts
    #: pitch at count 0, the rig's rest angle on its stop [deg]: per rig (`heli rig check`)
    pitch_zero_deg: Finite = PITCH_REST_DEG
    #: −1: Quanser's standard wiring (K_EC_P < 0); `heli rig check` confirms both signs
    pitch_sign: Literal[1, -1] = _CAL.pitch_sign  # type: ignore[assignment]
    yaw_sign: Literal[1, -1] = _CAL.yaw_sign  # type: ignore[assignment]
    velocity_cutoff_hz: Positive = VELOCITY_CUTOFF_HZ  #: filtered derivative for the rates

    def build(self) -> EncoderCalibration:
        return EncoderCalibration(
            self.pitch_counts_per_rev,
            self.yaw_counts_per_rev,
            math.radians(self.pitch_zero_deg),
            self.pitch_sign,
            self.yaw_sign,
        )


_LINK = SerialLink()


class SerialConfig(_Section):
    """The serial DAQ bridge (``--plant serial``); see docs/serial-protocol.md."""

    port: str | None = None  #: e.g. /dev/ttyUSB0, or the path `heli emulator` prints
    baudrate: Annotated[int, Field(ge=1200)] = _LINK.baudrate
    #: the device zeroes its outputs after this long without a valid command (host gone)
    watchdog_ms: Annotated[int, Field(ge=1, le=65535)] = _LINK.watchdog_ms
    #: no valid measurement this long after a command: the host stops safely (device gone)
    stale_ms: Positive = _LINK.stale_s * 1e3
    #: resend the last command when its answer is this late (a lost or corrupted frame)
    retry_ms: Positive = _LINK.retry_s * 1e3

    def build(self) -> SerialLink:
        """The link's settings (``port`` is the driver's own argument); ms become s."""
        return SerialLink(
            baudrate=self.baudrate,
            watchdog_ms=self.watchdog_ms,
            stale_s=self.stale_ms / 1e3,
            retry_s=self.retry_ms / 1e3,
        )


_Channel = Annotated[int, Field(ge=0)]
_CARD = QuanserCard()


class QuanserConfig(_Section):
    """A Quanser HIL card (``--plant quanser``), through Quanser's own Python API."""

    card_type: str = _CARD.card_type
    card_id: str = _CARD.card_id
    encoder_channels: tuple[_Channel, _Channel] = _CARD.encoder_channels
    analog_channels: tuple[_Channel, _Channel] = _CARD.analog_channels
    #: the card zeroes its outputs after this long without reload
    watchdog_s: Positive = _CARD.watchdog_s
    #: motor volts per card volt, per axis; no default: a quanser run without them is refused
    #: (VoltPAQ-X2 at ×3: 3 and 3; UPM cables: pitch 5, yaw 3). Every voltage scales with them
    pitch_amplifier_gain: Positive | None = _CARD.pitch_amplifier_gain
    yaw_amplifier_gain: Positive | None = _CARD.yaw_amplifier_gain
    dac_range_v: Positive = _CARD.dac_range_v  #: the card's analog output range ± [V]
    #: digital outputs to the amplifier's enable input, high while a run is armed
    enable_channels: Annotated[tuple[_Channel, ...], Field(max_length=8)] = _CARD.enable_channels
    #: the card's analog / digital output counts (all get a watchdog expiration state);
    #: unset: asked from the card
    analog_output_count: Annotated[int, Field(ge=2)] | None = _CARD.analog_output_count
    digital_output_count: Annotated[int, Field(ge=0)] | None = _CARD.digital_output_count  #: same
    #: set_card_specific_options at open; unset: the card type's own (drivers/quanser.py
    #: CARDS: the Q8-USB's as QUARC sets them, the Q2-USB's, none for a QPID-e); "" sets none
    card_options: str | None = _CARD.card_options

    @field_validator("card_type")
    @classmethod
    def _known_card(cls, card_type: str) -> str:
        if card_type not in CARDS:
            raise ValueError(f"not a card the driver knows; use one of {', '.join(CARDS)}")
        return card_type

    def build(self) -> QuanserCard:
        """The card's settings, key for field."""
        return QuanserCard(**self.model_dump())


class PlantConfig(_Section):
    """``[plant]``: which plant, its true parameters, limits and driver settings."""

    kind: PlantKind = PlantKind.SIM  #: the simulator, the serial DAQ or a Quanser HIL card
    #: RK4 steps of the simulated plant per sample period (the voltage held between samples)
    substeps: Annotated[int, Field(ge=1, le=100)] = 1
    params: ModelParams = ModelParams()
    scale: ModelScale = ModelScale()
    realism: RealismConfig = RealismConfig()
    #: driver-side clamp; an axis unset: ±24 V in sim, the rig's ±24 V / ±15 V on hardware
    limits: LimitsConfig | None = None
    calibration: CalibrationConfig = CalibrationConfig()
    serial: SerialConfig = SerialConfig()
    quanser: QuanserConfig = QuanserConfig()

    def true_params(self) -> HeliParams:
        """The simulated plant: ``[plant.params]`` times ``[plant.scale]``."""
        given, factor = self.params.model_dump(), self.scale.model_dump()
        return HeliParams(**{name: value * factor[name] for name, value in given.items()})

    def default_limits(self) -> VoltageLimits:
        """The plant kind's own limits [V]: the rig's amplifiers (±24 V pitch, ±15 V yaw) on
        hardware, the seed's ±24 V on both axes in the simulator."""
        from drivers.base import RIG_LIMITS

        return RIG_LIMITS if self.kind.hardware else VoltageLimits()

    def voltage_limits(self) -> VoltageLimits:
        """The limits the driver enforces [V]: ``[plant.limits]``, each axis it leaves out
        taken from :meth:`default_limits`."""
        default = self.default_limits()
        return default if self.limits is None else self.limits.build(default)


_SEED = ControllerParams()
_CLASSIC = ClassicFunnel()


class ClassicConfig(_Section):
    """``[controller.classic]``: the conventional-PPC baseline (``run.variant = "classic_ppc"``):
    its funnel ρ(t) = (ρ0 − ρ∞)e^(−l t) + ρ∞ and what a breach of it does."""

    rho0: Positive = _CLASSIC.rho0  #: ρ(0) [rad]; a start with |e(0)| ≥ rho0 is infeasible
    #: ρ(∞) [rad]; unset: the global funnel's end I(k_m) = √ϑ k_m/√(1 − k_m²)
    rho_inf: Positive | None = _CLASSIC.rho_inf
    decay: Positive | None = _CLASSIC.decay  #: l [1/s]; unset: the global ``decay`` λ
    funnel_policy: FunnelPolicy = _CLASSIC.funnel_policy  #: on a breach |e/ρ| ≥ 1 − margin

    def build(self) -> ClassicFunnel:
        return ClassicFunnel(**self.model_dump())


_LQR_I = LqrIParams()
_PID = PidParams()
AxisGains = tuple[NonNegative, NonNegative]


class LqrIConfig(_Section):
    """``[controller.lqr_i]``: the LQR-I baseline (``run.variant = "lqr_i"``), Quanser's
    courseware weights by default; K is computed at the start from these and
    ``[controller.model]`` (python-control) and kept in the recording."""

    #: weights on e_θ, e_φ [1/rad²], ė_θ, ė_φ [s²/rad²], ∫e_θ, ∫e_φ [1/(rad² s²)]
    q: tuple[NonNegative, NonNegative, NonNegative, NonNegative, NonNegative, NonNegative] = (
        _LQR_I.q
    )
    r: tuple[Positive, Positive] = _LQR_I.r  #: weights on V_pitch, V_yaw [1/V²]
    integral_limit_v: Positive = _LQR_I.integral_limit_v  #: an integrator's share of V [V]
    gravity_feedforward: bool = _LQR_I.gravity_feedforward  #: m g l_cm cos θ_d / K_pp
    #: B₂⁻¹ (ẍ_d + D/J ẋ_d): ours; false is the courseware's regulator exactly
    reference_feedforward: bool = _LQR_I.reference_feedforward

    def build(self) -> LqrIParams:
        return LqrIParams(**self.model_dump())


class PidConfig(_Section):
    """``[controller.pid]``: the PID baseline (``run.variant = "pid"``), per axis (pitch, yaw);
    the defaults place a triple pole at −4 rad/s on the nominal model (README: baselines)."""

    kp: AxisGains = _PID.kp  #: [V/rad]
    ki: AxisGains = _PID.ki  #: [V/(rad s)]
    kd: AxisGains = _PID.kd  #: [V s/rad]
    integral_limit_v: Positive = _PID.integral_limit_v  #: an integrator's share of V [V]
    gravity_feedforward: bool = _PID.gravity_feedforward  #: m g l_cm cos θ_d / K_pp
    reference_feedforward: bool = _PID.reference_feedforward  #: B₂⁻¹ (ẍ_d + D/J ẋ_d)

    def build(self) -> PidParams:
        return PidParams(**self.model_dump())


class ControllerConfig(_Section):
    """``[controller]``: gains and design choices; ``[controller.model]`` the nominal model,
    ``[controller.classic]`` the conventional-PPC baseline."""

    k1: tuple[Positive, Positive] = _SEED.k1
    k2: tuple[Positive, Positive] = _SEED.k2
    gamma_w: NonNegative = _SEED.gamma_w
    psi_xi: NonNegative = _SEED.psi_xi
    sigma_w: NonNegative = _SEED.sigma_w
    sigma_xi: NonNegative = _SEED.sigma_xi
    k_m: Annotated[float, Field(gt=0, lt=1)] = _SEED.k_m
    decay: Positive = _SEED.decay
    vartheta: Positive = _SEED.vartheta
    beta: Positive = _SEED.beta
    epsilon: Positive = _SEED.epsilon
    nodes: Annotated[int, Field(ge=1, le=4096)] = _SEED.nodes
    rbf_variance: Positive = _SEED.rbf_variance
    rbf_centre_range: Positive = _SEED.rbf_centre_range
    #: the saturation the controller designs for, per axis [V]; unset: the plant's limits
    #: (the largest ±range inside them: :meth:`Config.u_max_v`); never above them
    u_max: tuple[Positive, Positive] | None = None
    gain_floor: Annotated[float, Field(gt=0, le=1)] = _SEED.gain_floor
    funnel_policy: FunnelPolicy = _SEED.funnel_policy
    funnel_margin: Annotated[float, Field(gt=0, lt=0.5)] = _SEED.funnel_margin
    #: ``seed`` (the paper's v = (P H)⁻¹ rhs) or ``saturation_aware`` (README: allocation)
    allocation: Allocation = _SEED.allocation
    model: ModelParams = ModelParams()
    classic: ClassicConfig = ClassicConfig()
    lqr_i: LqrIConfig = LqrIConfig()
    pid: PidConfig = PidConfig()
    #: a plug-in law's parameters (its params dataclass's fields: ``heli laws NAME``)
    law: dict[str, Any] = {}

    def build(
        self,
        variant: Variant | str,
        seed: int,
        u_max: tuple[float, float],
        law_from: str | None = None,
    ) -> ControllerParams:
        """The law's parameters for ``variant``, RBF seed ``seed`` and saturation ``u_max`` [V]
        (:meth:`Config.controller_params` takes them from the whole config); a plug-in's
        name is found (:func:`heli_service.plugin.find`, from ``law_from`` if given) and its
        ``[controller.law]`` validated: a one-line ConfigError for either."""
        data = self.model_dump(exclude={"model", "classic", "lqr_i", "pid", "u_max", "law"})
        plugin, plugin_params = None, None
        if not isinstance(variant, Variant):
            from heli_service import plugin as plugins

            plugin = plugins.find(variant, law_from)
            plugin_params = plugin.parameters(self.law)
        elif self.law:
            raise ConfigError(
                f"[controller.law] is a plug-in law's; the built-in law {str(variant)!r} does"
                f" not take it ({', '.join(self.law)})"
            )
        return ControllerParams(
            **data,
            u_max=u_max,
            variant=variant,
            rbf_seed=seed,
            model=self.model.build(),
            classic=self.classic.build(),
            lqr_i=self.lqr_i.build(),
            pid=self.pid.build(),
            plugin=plugin,
            plugin_params=plugin_params,
        )


MAX_MOVES = 64  #: the most set-points a ``steps`` reference may have


_SINE = Sine()  #: the paper's reference, whose defaults the config keeps


class ReferenceConfig(_Section):
    """``sine`` (the paper's), ``steps`` (smooth moves between set-points) or ``hold``."""

    kind: Literal["sine", "steps", "hold"] = "sine"  #: which reference (the keys below say whose)
    pitch_amplitude: Finite = _SINE.pitch_amplitude  #: sine: [rad] (the paper's π/12)
    yaw_amplitude: Finite = _SINE.yaw_amplitude  #: sine: [rad] (the paper's π/9)
    frequency_rad_s: NonNegative = _SINE.frequency_rad_s  #: sine: ω [rad/s]
    pitch_offset: Finite = 0.0  #: every kind: added to pitch [rad] (hold: the set-point)
    yaw_offset: Finite = 0.0  #: every kind: added to yaw [rad] (hold: the set-point)
    #: at most MAX_MOVES moves: the loop sums every move passed each sample (~0.25 µs each)
    #: steps: when each move starts [s]
    times_s: Annotated[list[NonNegative], Field(max_length=MAX_MOVES)] = [1.0]
    pitch: Annotated[list[Finite], Field(max_length=MAX_MOVES)] = [0.2]  #: steps: set-points [rad]
    yaw: Annotated[list[Finite], Field(max_length=MAX_MOVES)] = [0.3]  #: steps: set-points [rad]
    transition_s: Positive = 1.0  #: steps: how long each smooth move takes [s]
    #: a change of reference during a run blends from the reference in force into this one
    #: over at least this long [s] (bumpless: value, rate and acceleration continuous); the
    #: loop lengthens it where the blend would ask more than the rig can follow
    blend_s: Positive = 1.0

    @model_validator(mode="after")
    def _same_lengths(self) -> ReferenceConfig:
        if not len(self.times_s) == len(self.pitch) == len(self.yaw):
            raise ValueError("times_s, pitch and yaw must have the same length")
        if any(b < a for a, b in zip(self.times_s, self.times_s[1:], strict=False)):
            raise ValueError("times_s must be non-decreasing")
        return self

    def build(self) -> Reference:
        if self.kind == "sine":
            return Sine(
                self.pitch_amplitude,
                self.yaw_amplitude,
                self.frequency_rad_s,
                self.pitch_offset,
                self.yaw_offset,
            )
        if self.kind == "hold":
            return Hold(self.pitch_offset, self.yaw_offset)
        return Steps(
            tuple(self.times_s),
            tuple(self.pitch),
            tuple(self.yaw),
            self.transition_s,
            self.pitch_offset,
            self.yaw_offset,
        )


class SafetyConfig(_Section):
    """Limits that trip a safe stop (DESIGN §7); angles in rad."""

    pitch_limit_rad: Positive = RIG_PITCH_LIMIT_RAD  #: |pitch| beyond this trips a stop [rad]
    yaw_limit_rad: Positive = 2.0 * math.pi  #: |yaw| beyond this trips a stop [rad]
    #: late samples allowed within any ``deadline_miss_window_s`` (real time only): the
    #: isolated misses of a shared machine pass (~0.3-2 % of samples on a 2-vCPU VM beside a
    #: busy core), a stall of ~0.1 s or a loop that falls behind for good trips
    deadline_miss_budget: Annotated[int, Field(ge=0)] = 100
    deadline_miss_window_s: Positive = 1.0  #: the sliding window of the budget [s]
    #: the voltage limits ramp from 0 to the plant's over this long from the first sample [s];
    #: unset: the plant kind's (:data:`SOFT_START_S`: 1 s on hardware, none in the simulator)
    soft_start_s: NonNegative | None = None


#: the soft start of each plant kind [s] (``safety.soft_start_s`` unset): on hardware the
#: first samples of a start from rest saturate both motors (+24 V / −15 V at once); a 1 s ramp
#: takes the step out of the gears and gives the operator that second at reduced voltage (the
#: pitch motor passes the ~9.4 V that lifts the body off its stop at 0.4 s). None in the
#: simulator: the paper's scenario is a step of full authority, and stays bit for bit.
SOFT_START_S = {"sim": 0.0, "serial": 1.0, "quanser": 1.0}


#: a run's label, the last word of its recording's name (letters, digits, ``_.-``)
LABEL_PATTERN = r"^[A-Za-z0-9_.-]{1,40}$"


class RecordingConfig(_Section):
    """``[recording]``: where and how often runs are recorded."""

    enabled: bool = True  #: write a recording (``heli run --no-record``: off)
    dir: str = "recordings"  #: the folder of the recordings
    path: str | None = None  #: explicit file; default is a time-sorted name under ``dir``
    #: a word for the default file name, ``<run id>-<label>.rrd`` (kept in the recorded config)
    label: Annotated[str, Field(pattern=LABEL_PATTERN)] | None = None
    #: rows per send; default: 1/5 s of samples in real time (live viewers); as fast as
    #: possible, whatever was done in each second of wall time
    block_samples: Annotated[int, Field(ge=1, le=100_000)] | None = None
    flush_interval_s: Positive = 1.0  #: the recorder writes to disk at least this often [s]
    #: how long the end of a run waits for the recorder to close the file, before it kills
    #: the recorder and keeps what was flushed (a ``.partial``) [s]
    close_timeout_s: Positive = 3.0
    #: a recorder that has taken nothing off its queue for this long is stalled: it is killed
    #: and the run goes on unrecorded, and says so [s]
    stall_s: Positive = 2.0


class RunConfig(_Section):
    """``[run]``: duration, rate, seed, variant, initial state, pacing."""

    duration_s: Annotated[float, Field(gt=0, le=86_400, allow_inf_nan=False)] = 20.0  #: [s]
    #: the control loop's rate [Hz]: one sample, one law step, one voltage per period
    rate_hz: Annotated[float, Field(ge=1, le=20_000, allow_inf_nan=False)] = 1000.0
    seed: Annotated[int, Field(ge=0)] = 0  #: seed of the RBF centres (and the plant's noise)
    #: the law: ppc (global, the seed) | no_ppc | classic_ppc | lqr_i | pid, or an installed
    #: plug-in's name (``heli laws`` lists them all)
    variant: LawName = _SEED.variant
    #: ``module:attribute`` of a plug-in law a local run loaded (``heli run --law``), so
    #: that every process of the run (a sweep's workers) finds it; not a remote start's
    law_from: str | None = None
    #: the simulated plant's initial state: pitch, yaw [rad], their rates [rad/s]
    x0: tuple[Finite, Finite, Finite, Finite] = (0.2, 0.2, 0.2, 0.2)
    realtime: bool = False  #: pace the loop to the wall clock (always, on hardware)
    #: real time: the loop sleeps to each deadline and busy-waits only this last stretch
    #: [s], which covers the usual wake-up latency (~50-100 µs here). Keep it well under the
    #: period: a loop that spins most of it is a busy process, and two of those on a 2-vCPU
    #: VM get ~100 ms stalls from the hypervisor (DESIGN §12).
    spin_s: Annotated[float, Field(ge=0, le=0.1, allow_inf_nan=False)] = 5e-5
    #: real time: 1-99 runs the loop's thread SCHED_FIFO at this priority with memory locked
    #: where the process may (root, or CAP_SYS_NICE and CAP_IPC_LOCK, or rtprio and memlock
    #: limits; elsewhere one line says so and the run goes on at normal priority); 0 = normal
    #: scheduling, asked for nothing. It matters when the machine has more runnable threads
    #: than cores (README, Real time on a small machine)
    realtime_priority: Annotated[int, Field(ge=0, le=99)] = DEFAULT_REALTIME_PRIORITY
    settle_s: NonNegative = 2.0  #: metrics are also reported from this time on
    #: the band of the ``settling_time_s`` metric: |e| ≤ this from then on [rad]
    settling_band_rad: Positive = DEFAULT_SETTLING_BAND_RAD

    @model_validator(mode="after")
    def _at_least_one_sample(self) -> RunConfig:
        if round(self.duration_s * self.rate_hz) < 1:
            raise ValueError(
                f"duration_s = {self.duration_s:g} s is shorter than one sample period "
                f"(1/rate_hz = {1.0 / self.rate_hz:g} s)"
            )
        return self


class ServiceConfig(_Section):
    """``heli serve`` settings; command-line options override them."""

    rig: str | None = None  #: default rig1
    listen: str | None = None  #: default tcp/127.0.0.1:7447 (loopback only)
    connect: str | None = None  #: a `heli router` to join, e.g. tcp/lab-router:7447
    recordings: str | None = None  #: default: recording.dir
    zenoh_config: str | None = None  #: a Zenoh JSON5 file (auth, TLS, access control)
    #: the largest request body a command may carry [bytes]; a larger one is refused unread
    max_body_bytes: Annotated[int, Field(ge=256, le=1 << 20)] = 8192
    #: the laws an operator's start may name (default every built-in one); a start naming
    #: another is refused before anything is loaded for it
    #: (a plug-in's name too, when its package is installed on this machine)
    laws: Annotated[list[LawName], Field(min_length=1)] = list(Variant)


class Config(_Section):
    """The whole configuration of one run."""

    run: RunConfig = RunConfig()
    plant: PlantConfig = PlantConfig()
    controller: ControllerConfig = ControllerConfig()
    reference: ReferenceConfig = ReferenceConfig()
    safety: SafetyConfig = SafetyConfig()
    recording: RecordingConfig = RecordingConfig()
    service: ServiceConfig = ServiceConfig()

    @property
    def soft_start_s(self) -> float:
        """How long the voltage limits ramp up from the first sample [s] (``safety.soft_start_s``,
        else the plant kind's :data:`SOFT_START_S`)."""
        given = self.safety.soft_start_s
        return SOFT_START_S[str(self.plant.kind)] if given is None else given

    @property
    def realtime(self) -> bool:
        """Paced to the wall clock: asked for (``run.realtime``), and always on hardware."""
        return is_realtime(self.run.realtime, self.plant.kind)

    def u_max_v(self) -> tuple[float, float]:
        """The saturation the controller designs for, per axis [V]: ``controller.u_max``, or
        unset the plant's limits (the largest ±range inside ``plant.limits``; the rig's ±24 V
        / ±15 V on hardware), so the controller never counts on a voltage the driver clips.

        ConfigError when it is unset and the plant's limits hold no ±range on an axis.
        """
        if self.controller.u_max is not None:
            return self.controller.u_max
        symmetric = self.plant.voltage_limits().symmetric()
        for axis, magnitude in zip(("pitch", "yaw"), symmetric, strict=True):
            if magnitude <= 0.0:
                raise ConfigError(
                    f"plant.limits.{axis}_v {plant_limit(self, axis)} allows no voltage of one "
                    "sign, so controller.u_max cannot follow it; set controller.u_max"
                )
        return symmetric

    def controller_params(self) -> ControllerParams:
        """The control law of this run: ``[controller]`` with ``run.variant``, ``run.seed``
        (the RBF centres) and :meth:`u_max_v`."""
        return self.controller.build(
            self.run.variant, self.run.seed, self.u_max_v(), self.run.law_from
        )


def plant_limit(cfg: Config, axis: str) -> str:
    """``[-15, 15] V``: the plant's voltage limits on ``axis`` (pitch or yaw), for messages."""
    limits = cfg.plant.voltage_limits()
    return f"[{getattr(limits, f'{axis}_min'):g}, {getattr(limits, f'{axis}_max'):g}] V"


def failing_key(err: ValidationError) -> str:
    """The dotted key (or request field) of the first validation error."""
    loc = list(err.errors()[0]["loc"])
    while loc and isinstance(loc[-1], int):  # name the key, not the list element
        loc.pop()
    return ".".join(str(part) for part in loc if not str(part).startswith("function-")) or "(top)"


def describe(err: ValidationError, noun: str = "key") -> str:
    """The first validation error as one line naming the key (or request field)."""
    first = err.errors()[0]
    loc = list(first["loc"])
    while loc and isinstance(loc[-1], int):
        loc.pop()
    key = failing_key(err)
    if first["type"] == "extra_forbidden":
        return f"unknown {noun} '{key}'"
    if first["type"] == "missing" and len(loc) < len(first["loc"]):
        return f"'{key}': too few values"
    got = first.get("input")
    shown = "" if isinstance(got, dict) else f" (got {clipped(repr(got))})"
    msg = first["msg"].removeprefix("Value error, ")
    return f"'{key}': {msg[0].lower()}{msg[1:]}{shown}"


def clipped(text: str, limit: int = 60) -> str:
    """``text`` cut to ``limit`` characters, "..." marking a cut (for one-line errors)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def dotted_keys(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"run": {"rate_hz": 1000}}`` → ``{"run.rate_hz": 1000}`` (the inverse of
    :func:`set_path`; lists and empty tables stay values)."""
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping) and value:
            flat.update(dotted_keys(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def set_path(data: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    """Return ``data`` with ``value`` at the dotted key ``a.b.c`` (for overrides)."""
    head, *rest = dotted.split(".")
    nested: Any = value
    for part in reversed(rest):
        nested = {part: nested}
    return _merge(data, {head: nested})


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file into plain data, as a :class:`ConfigError` on any failure."""
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"config path {path} is a folder, not a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc.strerror}") from None


def load(path: Path | None = None, overrides: dict[str, Any] | None = None) -> Config:
    """Validate ``path`` (optional TOML) with dotted-key ``overrides`` applied on top."""
    data: dict[str, Any] = read_toml(path) if path is not None else {}
    for dotted, value in (overrides or {}).items():
        data = set_path(data, dotted, value)
    return validate(data, source=str(path) if path else "options")


def validate(data: dict[str, Any], source: str = "config") -> Config:
    """Plain data → :class:`Config`, or a one-line :class:`ConfigError`."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        error = ConfigError(f"{source}: {describe(exc)}")
        error.key = failing_key(exc)
        raise error from None
