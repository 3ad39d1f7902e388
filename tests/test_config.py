"""The run configuration: defaults taken from the core, validation, overrides, TOML files."""

from __future__ import annotations

import dataclasses
import inspect
import math
from pathlib import Path

import pytest
from pydantic import ValidationError

from drivers.base import RIG_LIMITS, SerialLink, VoltageLimits
from drivers.calibration import PITCH_REST_RAD, EncoderCalibration
from drivers.quanser import QuanserCard, QuanserHILDriver
from drivers.serial_daq import SerialDriver
from drivers.sim import Realism
from heli_service import config
from heli_service.core.controller import ClassicFunnel, ControllerParams, Variant
from heli_service.core.model import HeliParams
from heli_service.errors import ConfigError
from heli_service.run.plant import open_plant
from heli_service.run.safety import check_ceilings


def _fields(obj) -> dict:
    """A dataclass's fields by name, one level deep (nested dataclasses kept as values)."""
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def _defaults(function) -> dict:
    return {
        name: param.default
        for name, param in inspect.signature(function).parameters.items()
        if param.default is not inspect.Parameter.empty
    }


# -- defaults: each stated once, in the core or the driver, and the config takes it ---------


def test_controller_defaults_are_controller_params():
    built = config.Config().controller_params()
    assert _fields(built) == _fields(ControllerParams())
    # every field of ControllerParams is a key of [controller], except the two from [run] and
    # a plug-in's law and parameters, which [controller.law] stands for
    keys = set(config.ControllerConfig.model_fields)
    own = {"variant", "rbf_seed", "plugin", "plugin_params"}
    assert keys == set(_fields(ControllerParams())) - own | {"law"}
    assert set(config.ClassicConfig.model_fields) == set(_fields(ClassicFunnel()))
    assert config.ClassicConfig().build() == ClassicFunnel()
    for variant in Variant:
        cfg = config.load(overrides={"run.variant": str(variant), "run.seed": 7})
        assert (cfg.controller_params().variant, cfg.controller_params().rbf_seed) == (variant, 7)


def test_the_classic_funnel_defaults_follow_the_global_law():
    """ρ∞ = I(k_m) = √ϑ k_m/√(1 − k_m²) and l = λ from the controller's own values (DESIGN §2),
    ρ0 = 0.5 rad, breach policy abort; explicit values win."""
    assert config.Config().controller_params().classic_funnel() == pytest.approx(
        (0.5, math.sqrt(2.0) * 0.03 / math.sqrt(1 - 0.03**2), 1.5), rel=1e-15
    )
    assert config.Config().controller.classic.funnel_policy == "abort"
    moved = {"controller.k_m": 0.2, "controller.vartheta": 0.5, "controller.decay": 2.5}
    derived = config.load(overrides=moved).controller_params().classic_funnel()
    assert derived == pytest.approx((0.5, math.sqrt(0.5) * 0.2 / math.sqrt(0.96), 2.5), rel=1e-15)
    given = {"controller.classic.rho_inf": 0.1, "controller.classic.decay": 0.7}
    explicit = config.load(overrides={**moved, **given, "controller.classic.rho0": 0.9})
    assert explicit.controller_params().classic_funnel() == (0.9, 0.1, 0.7)


def test_run_global_ppc_is_gone_from_the_config():
    assert _error(config.validate, {"run": {"global_ppc": False}}) == (
        "config: unknown key 'run.global_ppc'"
    )
    assert config.validate({"run": {"variant": "classic_ppc"}}).run.variant is Variant.CLASSIC_PPC


@pytest.mark.parametrize(
    "overrides, u_max",
    [
        ({}, (24.0, 24.0)),  # the simulator's ±24 V, the seed's
        ({"plant.limits.yaw_v": [-15.0, 15.0]}, (24.0, 15.0)),
        ({"plant.limits.pitch_v": [-5.0, 20.0], "plant.limits.yaw_v": [-9, 12]}, (5.0, 9.0)),
        ({"plant.kind": "serial"}, (24.0, 15.0)),  # the rig's amplifiers
        ({"plant.kind": "quanser"}, (24.0, 15.0)),
        ({"plant.kind": "serial", "plant.limits.yaw_v": [-10.0, 10.0]}, (24.0, 10.0)),
        ({"controller.u_max": [8.0, 6.0]}, (8.0, 6.0)),  # explicit, within the plant's
    ],
)
def test_u_max_follows_the_plants_limits(overrides, u_max):
    """Unset, the controller designs for the largest ±range the plant applies on each axis."""
    cfg = config.load(overrides=overrides)
    assert cfg.u_max_v() == u_max and cfg.controller_params().u_max == u_max


def test_u_max_cannot_follow_a_one_sided_limit():
    cfg = config.load(overrides={"plant.limits.yaw_v": [0.0, 15.0]})
    assert _error(lambda c: c.u_max_v(), cfg) == (
        "plant.limits.yaw_v [0, 15] V allows no voltage of one sign, so controller.u_max cannot "
        "follow it; set controller.u_max"
    )


def test_model_defaults_are_heli_params():
    assert _fields(config.ModelParams().build()) == _fields(HeliParams())
    assert set(config.ModelParams.model_fields) == set(_fields(HeliParams()))
    assert set(config.ModelScale.model_fields) == set(_fields(HeliParams()))
    assert config.PlantConfig().true_params() == HeliParams()
    assert config.Config().controller_params().model == HeliParams()


def test_realism_defaults_are_the_simulators():
    built = config.RealismConfig().build(config.CalibrationConfig())
    assert _fields(built) == _fields(Realism())
    assert set(config.RealismConfig.model_fields) == set(_fields(Realism())) - {
        "pitch_counts_per_rev",  # from [plant.calibration]
        "yaw_counts_per_rev",
    }


def test_limits_default_to_the_drivers():
    assert config.LimitsConfig().build(VoltageLimits()) == VoltageLimits()
    assert config.PlantConfig().voltage_limits() == VoltageLimits()
    assert config.PlantConfig(kind="serial").voltage_limits() == RIG_LIMITS
    given = config.PlantConfig(limits=config.LimitsConfig(yaw_v=(-15.0, 10.0)))
    assert given.voltage_limits() == VoltageLimits(-24.0, 24.0, -15.0, 10.0)


@pytest.mark.parametrize("kind", ["quanser", "serial"])
def test_a_limit_left_out_takes_the_rigs_own_on_hardware(kind):
    """``[plant.limits]`` with only pitch_v: yaw keeps the rig's ±15 V (Quanser's setup script:
    "YAW limited to 15 V"), not the simulator's ±24 V, and the start is not refused."""
    cfg = config.validate({"plant": {"kind": kind, "limits": {"pitch_v": [-20, 20]}}})
    assert cfg.plant.voltage_limits() == VoltageLimits(-20.0, 20.0, -15.0, 15.0)
    check_ceilings(cfg)  # within the rig's ratings
    sim = config.validate({"plant": {"limits": {"pitch_v": [-20, 20]}}})
    assert sim.plant.voltage_limits() == VoltageLimits(-20.0, 20.0, -24.0, 24.0)


def test_a_limit_beyond_the_rigs_rating_is_named_by_its_key():
    cfg = config.validate({"plant": {"kind": "quanser", "limits": {"yaw_v": [-20, 20]}}})
    with pytest.raises(ConfigError) as refused:
        check_ceilings(cfg)
    assert str(refused.value) == (
        "plant.limits.yaw_v [-20, 20] V exceeds the rig's yaw amplifier rating [-15, 15] V"
        " (Quanser: pitch limited to 24 V, yaw to 15 V); lower it, or leave it out to take"
        " the rig's"
    )


def test_calibration_defaults_are_the_encoders():
    cal = config.CalibrationConfig()
    assert cal.build() == EncoderCalibration()
    assert cal.build().pitch_zero_rad == PITCH_REST_RAD
    for driver in (SerialDriver.__init__, QuanserHILDriver.__init__):
        assert _defaults(driver)["velocity_cutoff_hz"] == cal.velocity_cutoff_hz
    assert config.RealismConfig().velocity_cutoff_hz == cal.velocity_cutoff_hz


def test_quanser_defaults_are_the_cards():
    assert config.QuanserConfig().build() == QuanserCard()
    assert _defaults(QuanserHILDriver.__init__)["card"] == QuanserCard()
    # every field of QuanserCard is a key of [plant.quanser], and no other
    assert set(config.QuanserConfig.model_fields) == set(_fields(QuanserCard()))
    given = config.QuanserConfig(
        card_id="1", analog_channels=(2, 3), pitch_amplifier_gain=5.0, yaw_amplifier_gain=3.0
    )
    assert given.build() == QuanserCard(
        card_id="1", analog_channels=(2, 3), pitch_amplifier_gain=5.0, yaw_amplifier_gain=3.0
    )
    # no gain by default (a run is refused without them), Quanser's pitch sign (K_EC_P < 0)
    assert QuanserCard().pitch_amplifier_gain is None and QuanserCard().yaw_amplifier_gain is None
    assert config.CalibrationConfig().pitch_sign == -1
    with pytest.raises(ValidationError):  # the one shared gain is gone: per axis now
        config.QuanserConfig(amplifier_gain=3.0)


def test_serial_defaults_are_the_links():
    assert config.SerialConfig().build() == SerialLink()
    assert _defaults(SerialDriver.__init__)["link"] == SerialLink()
    # every field of SerialLink is a key of [plant.serial] (in ms where the link has s),
    # except the handshake's timeout; the port is the driver's own argument
    keys = set(config.SerialConfig.model_fields)
    renamed = {"stale_s": "stale_ms", "retry_s": "retry_ms"}
    link_keys = {renamed.get(name, name) for name in _fields(SerialLink())}
    assert keys == link_keys - {"handshake_timeout_s"} | {"port"}
    given = config.SerialConfig(baudrate=115_200, watchdog_ms=20, stale_ms=200, retry_ms=2)
    assert given.build() == SerialLink(115_200, 20, 0.2, 0.002)


# -- validation: one line naming the key ---------------------------------------------------


def _error(call, argument) -> str:
    """The ConfigError's message of ``call(argument)``, checked to be one line."""
    with pytest.raises(ConfigError) as caught:
        call(argument)
    message = str(caught.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize(
    "data, message",
    [
        ({"controller": {"k3": 1.0}}, "config: unknown key 'controller.k3'"),
        (
            {"plant": {"realism": {"quantise": True}}},
            "config: unknown key 'plant.realism.quantise'",
        ),
        ({"bogus": 1}, "config: unknown key 'bogus'"),
        ({"controller": {"k_m": 1.5}}, "config: 'controller.k_m': input should be less than 1"),
        ({"controller": {"k1": [1.0]}}, "config: 'controller.k1': too few values"),
        ({"controller": {"k1": [1.0, -2.0]}}, "config: 'controller.k1': input should be greater"),
        ({"controller": {"beta": math.inf}}, "config: 'controller.beta': input should be a finite"),
        ({"controller": {"funnel_policy": "x"}}, "config: 'controller.funnel_policy': input"),
        ({"plant": {"realism": {"velocity": "x"}}}, "config: 'plant.realism.velocity': input"),
        (
            {"plant": {"realism": {"input_delay_samples": -1}}},
            "config: 'plant.realism.input_delay_samples': input should be greater than or equal",
        ),
        (
            {"plant": {"calibration": {"pitch_counts_per_rev": 0}}},
            "config: 'plant.calibration.pitch_counts_per_rev': input should be greater",
        ),
        (
            {"plant": {"limits": {"pitch_v": [1.0, 24.0]}}},
            "config: 'plant.limits': pitch_v must satisfy min <= 0 <= max, got [1.0, 24.0]",
        ),
        ({"run": {"x0": [0.0, 0.0, 0.0, math.nan]}}, "config: 'run.x0': input should be a finite"),
        (
            {"run": {"duration_s": 1e-300}},
            "config: 'run': duration_s = 1e-300 s is shorter than one sample period",
        ),
        (
            {"run": {"duration_s": 0.04, "rate_hz": 10}},
            "config: 'run': duration_s = 0.04 s is shorter than one sample period (1/rate_hz = 0.1 s)",
        ),
    ],
)
def test_bad_values_are_one_line_naming_the_key(data, message):
    assert _error(config.validate, data).startswith(message)


def test_the_offending_value_is_shown():
    assert _error(config.validate, {"controller": {"k_m": 1.5}}).endswith("(got 1.5)")


# -- overrides and files -------------------------------------------------------------------


def test_dotted_overrides():
    cfg = config.load(overrides={"controller.k1": [1, 2], "plant.realism.quantize": True})
    assert cfg.controller.k1 == (1.0, 2.0)
    assert cfg.controller_params().k1 == (1.0, 2.0)
    assert cfg.plant.realism.quantize is True
    assert cfg.controller.k2 == ControllerParams().k2  # the rest keeps its defaults
    assert cfg.plant.realism.build(cfg.plant.calibration).velocity == Realism().velocity


def test_a_bad_override_is_named_after_options():
    with pytest.raises(ConfigError, match=r"^options: 'controller.k1': too few values$"):
        config.load(overrides={"controller.k1": [1]})


def test_set_path_merges_without_touching_its_input():
    data = {"controller": {"k1": [1, 1], "k2": [2, 2]}}
    assert config.set_path(data, "controller.k1", [3, 3]) == {
        "controller": {"k1": [3, 3], "k2": [2, 2]}
    }
    assert config.set_path(data, "plant.realism.quantize", True)["plant"] == {
        "realism": {"quantize": True}
    }
    assert data == {"controller": {"k1": [1, 1], "k2": [2, 2]}}


def test_a_file_with_overrides_on_top(tmp_path: Path):
    path = tmp_path / "run.toml"
    path.write_text("[controller]\nk1 = [5.0, 6.0]\nk2 = [7.0, 8.0]\n")
    cfg = config.load(path, overrides={"controller.k2": [9, 9]})
    assert cfg.controller.k1 == (5.0, 6.0) and cfg.controller.k2 == (9.0, 9.0)


def test_a_bad_value_in_a_file_names_the_file_and_the_key(tmp_path: Path):
    path = tmp_path / "bad.toml"
    path.write_text("[plant.realism]\ninput_delay_samples = 5000\n")
    with pytest.raises(ConfigError) as caught:
        config.load(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: 'plant.realism.input_delay_samples': ")
    assert "(got 5000)" in message and "\n" not in message


def test_read_toml_errors(tmp_path: Path):
    missing = tmp_path / "missing.toml"
    assert _error(config.read_toml, missing) == f"config file {missing} does not exist"
    assert (
        _error(config.read_toml, tmp_path) == f"config path {tmp_path} is a folder, not a TOML file"
    )
    broken = tmp_path / "broken.toml"
    broken.write_text("[controller\nk1 = 1\n")
    assert _error(config.read_toml, broken).startswith(f"config file {broken} is not valid TOML: ")
    good = tmp_path / "good.toml"
    good.write_text('[plant]\nkind = "sim"\n')
    assert config.read_toml(good) == {"plant": {"kind": "sim"}}


# -- the simulated plant built from the config ---------------------------------------------


@pytest.mark.parametrize(
    "counts, overrides",
    [
        ((64, 100), {"plant.calibration.pitch_counts_per_rev": 64}),
        ((4096, 8192), {}),  # the rig's encoders, by default
    ],
)
def test_sim_quantisation_uses_the_calibrations_counts_per_rev(counts, overrides):
    if overrides:
        overrides = {**overrides, "plant.calibration.yaw_counts_per_rev": counts[1]}
    quantized = config.load(overrides={**overrides, "plant.realism.quantize": True})
    plant, truth = open_plant(quantized), open_plant(config.load(overrides=overrides))
    lsb = (2.0 * math.pi / counts[0], 2.0 * math.pi / counts[1])
    seen: set[tuple[int, int]] = set()
    for _ in range(500):  # unpowered: the body falls in pitch and drifts in yaw
        plant.write(0.0, 0.0)
        truth.write(0.0, 0.0)
        m, t = plant.read(), truth.read()
        for measured, true, step in ((m.pitch, t.pitch, lsb[0]), (m.yaw, t.yaw, lsb[1])):
            assert measured == pytest.approx(round(true / step) * step, rel=0, abs=1e-12)
        seen.add((round(m.pitch / lsb[0]), round(m.yaw / lsb[1])))
    assert len({p for p, _ in seen}) > 3 and len({y for _, y in seen}) > 1  # crossed counts


def test_an_unknown_card_type_is_refused_by_the_config():
    assert _error(config.validate, {"plant": {"quanser": {"card_type": "q9"}}}) == (
        "config: 'plant.quanser.card_type': not a card the driver knows; use one of q8_usb, q8,"
        " q2_usb, qpid_e (got 'q9')"
    )
    assert config.validate(
        {"plant": {"quanser": {"card_type": "q2_usb"}}}
    ).plant.quanser.build().options == ("d0=digital;d1=digital;led=auto;update_rate=normal")
