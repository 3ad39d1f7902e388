"""drivers.quanser.QuanserHILDriver against tests/fake_quanser.py (a fake of Quanser's HIL API)."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from drivers.base import RIG_LIMITS
from drivers.calibration import EncoderCalibration
from drivers.quanser import (
    MISSING_GAINS,
    MISSING_SDK,
    DigitalExpiry,
    QuanserCard,
    QuanserHILDriver,
)
from heli_service import config
from heli_service.cli.app import app
from heli_service.errors import DriverError
from heli_service.run.loop import run_experiment
from tests.fake_quanser import (
    ERR_Q8_SERIES_EXPIRATIONS,
    ERR_TRANSFER_FAILED,
    ERR_WATCHDOG_CLEAR,
    REST_PITCH_RAD,
    Clock,
    DigitalState,
    FakeQuanserHardware,
    HILError,
    use_fake_sdk,
)

PERIOD = 1e-3
PITCH_LSB = 2 * math.pi / 4096
YAW_LSB = 2 * math.pi / 8192
#: a VoltPAQ-X2 at gain 3 on both axes (Quanser's setup_heli_2d)
VOLTPAQ = QuanserCard(pitch_amplifier_gain=3.0, yaw_amplifier_gain=3.0)


def voltpaq(**kwargs) -> QuanserCard:
    """The VoltPAQ rig's card with ``kwargs`` changed."""
    return dataclasses.replace(VOLTPAQ, **kwargs)


@pytest.fixture()
def fake() -> FakeQuanserHardware:
    return FakeQuanserHardware(clock="manual")  # deterministic: card time passes in reads


@pytest.fixture()
def driver(fake: FakeQuanserHardware):
    drv = QuanserHILDriver(VOLTPAQ, hil_module=fake, host_clock=fake.host_clock)
    yield drv
    drv.close()


def spy_dtypes(fake: FakeQuanserHardware) -> list[tuple[str, tuple[str, ...]]]:
    """Record the dtype of every array the driver hands to the API."""
    seen: list[tuple[str, tuple[str, ...]]] = []
    base = fake.HIL

    def wrap(name):
        method = getattr(base, name)

        def spy(self, *args):
            seen.append((name, tuple(a.dtype.name for a in args if isinstance(a, np.ndarray))))
            return method(self, *args)

        return spy

    names = (
        "write_analog",
        "write_digital",
        "set_encoder_counts",
        "set_encoder_quadrature_mode",
        "set_analog_output_ranges",
        "set_digital_directions",
        "get_integer_property",
        "watchdog_set_analog_expiration_state",
        "watchdog_set_digital_expiration_state",
        "task_create_encoder_reader",
        "task_read_encoder",
    )
    fake.HIL = type("SpyHIL", (base,), {n: wrap(n) for n in names})
    return seen


# --- opening ---------------------------------------------------------------------------------


def test_open_resets_and_arms_the_card_as_quarc_does(fake):
    """[QUARC C] order; every analog output 0 V; every digital output LOW asked first, then
    tristate once the Q8-series card refuses LOW (602; the fake's q8_usb keeps the Q8 rule)."""
    seen = spy_dtypes(fake)
    drv = QuanserHILDriver(
        voltpaq(enable_channels=(0,)), hil_module=fake, host_clock=fake.host_clock
    )
    card_ = fake.card
    # configured, but neither the watchdog nor the task runs before the first sample
    assert card_.call_names() == [
        "open",
        "set_card_specific_options",
        "watchdog_clear",
        "get_integer_property",
        "set_analog_output_ranges",
        "write_analog",
        "watchdog_set_analog_expiration_state",
        "set_digital_directions",
        "write_digital",
        "watchdog_set_digital_expiration_state",  # LOW: refused with 602
        "watchdog_set_digital_expiration_state",  # tristate
        "set_encoder_quadrature_mode",
        "set_encoder_counts",
        "task_create_encoder_reader",
    ]
    assert card_.calls[9][1]["states"] == [DigitalState.LOW] * 8
    assert drv.digital_expiry is DigitalExpiry.TRISTATE
    calls = dict(card_.calls)
    assert calls["open"] == {"card_type": "q8_usb", "card_identifier": "0"}
    # the options QUARC's generated q8_usb code sets, with its size argument (32)
    assert calls["set_card_specific_options"] == {
        "options": "update_rate=normal;decimation=1",
        "size": 32,
    }
    assert calls["get_integer_property"] == {"properties": [20, 22]}  # analog, digital outputs
    all8 = list(range(8))  # a Q8-USB has 8 analog and 8 digital outputs
    assert calls["set_analog_output_ranges"] == {
        "channels": all8,
        "minima": [-10.0] * 8,
        "maxima": [10.0] * 8,
    }
    assert calls["write_analog"] == {"channels": all8, "volts": [0.0] * 8}
    assert calls["watchdog_set_analog_expiration_state"] == {"channels": all8, "volts": [0.0] * 8}
    assert calls["set_digital_directions"] == {"inputs": [], "outputs": [0]}
    assert calls["write_digital"] == {"channels": [0], "values": [0]}  # amplifier off
    assert calls["watchdog_set_digital_expiration_state"] == {
        "channels": all8,
        "states": [DigitalState.TRISTATE] * 8,
    }
    assert calls["set_encoder_quadrature_mode"] == {"channels": [0, 1], "modes": [4, 4]}  # X4
    assert calls["set_encoder_counts"] == {"channels": [0, 1], "counts": [0, 0]}
    assert calls["task_create_encoder_reader"]["channels"] == [0, 1]
    assert calls["task_create_encoder_reader"]["samples_in_buffer"] == 100  # ceil(0.1 f)

    drv.read()
    names = card_.call_names()
    assert names[14:17] == ["watchdog_start", "task_start", "write_digital"]
    calls = dict(card_.calls[14:])
    assert calls["watchdog_start"] == {"timeout": 0.1}
    assert calls["task_start"] == {
        "clock": Clock.HARDWARE_CLOCK_0,
        "frequency": 1000.0,
        "num_samples": 0x7FFFFFFF,  # HIL.INFINITE in Quanser's wrapper
    }
    assert calls["write_digital"] == {"channels": [0], "values": [1]}  # amplifier on
    assert card_.digital[0] == 1
    drv.write(1.0, 1.0)
    assert dict(seen) == {
        "write_analog": ("uint32", "float64"),
        "write_digital": ("uint32", "int8"),
        "set_encoder_counts": ("uint32", "int32"),
        "set_encoder_quadrature_mode": ("uint32", "int32"),
        "set_analog_output_ranges": ("uint32", "float64", "float64"),
        "set_digital_directions": ("uint32", "uint32"),
        "get_integer_property": ("int32", "int32"),
        "watchdog_set_analog_expiration_state": ("uint32", "float64"),
        "watchdog_set_digital_expiration_state": ("uint32", "int32"),
        "task_create_encoder_reader": ("uint32",),
        "task_read_encoder": ("int32",),
    }
    drv.close()
    assert card_.digital[0] == 0  # amplifier off again


def test_output_counts_from_the_config_are_not_asked_from_the_card(fake):
    QuanserHILDriver(
        voltpaq(analog_output_count=8, digital_output_count=8), hil_module=fake
    ).close()
    assert "get_integer_property" not in fake.card.call_names()


@pytest.mark.parametrize("counts", [(2, 8), (8, 0)])
def test_a_partial_expiration_setup_is_refused_by_a_q8_with_error_614(fake, counts):
    """Told too few outputs, the driver leaves some without an expiration state: the Q8 says 614."""
    drv = QuanserHILDriver(
        voltpaq(analog_output_count=counts[0], digital_output_count=counts[1]),
        hil_module=fake,
        host_clock=fake.host_clock,
    )
    with pytest.raises(DriverError) as err:
        drv.read()
    msg = str(err.value)
    assert f"(HIL error {ERR_Q8_SERIES_EXPIRATIONS})" in msg and "every analog and digital" in msg
    assert "\n" not in msg
    assert not fake.card.watchdog_running  # nothing left armed
    drv.close()


def test_amplifier_gains_are_required_in_one_line(fake):
    for given in (QuanserCard(), QuanserCard(pitch_amplifier_gain=3.0)):
        with pytest.raises(DriverError) as err:
            QuanserHILDriver(given, hil_module=fake, host_clock=fake.host_clock)
        msg = str(err.value)
        assert msg == MISSING_GAINS and "\n" not in msg
        assert "pitch_amplifier_gain" in msg and "yaw_amplifier_gain" in msg
        assert "VoltPAQ-X2" in msg and "pitch 3, yaw 3" in msg and "pitch 5" in msg
    assert fake.card.open_count == 0


def test_a_failed_task_start_leaves_the_watchdog_stopped(fake, monkeypatch):
    drv = QuanserHILDriver(
        voltpaq(enable_channels=(0,)), hil_module=fake, host_clock=fake.host_clock
    )

    def broken(self, *args):
        raise HILError(-1004)

    monkeypatch.setattr(fake.HIL, "task_start", broken)
    with pytest.raises(DriverError, match="starting the encoder task failed"):
        drv.read()
    card_ = fake.card
    assert not card_.watchdog_running and not card_.watchdog_expired
    assert card_.digital[0] == 0 and card_.motor_volts == (0.0, 0.0)
    assert card_.call_names()[-5:] == [
        "watchdog_start",
        "watchdog_stop",
        "watchdog_clear",
        "write_analog",
        "write_digital",
    ]
    drv.close()
    assert not card_.closed_with_watchdog_running and not card_.closed_with_tasks


def test_a_failed_enable_stops_task_and_watchdog(fake, monkeypatch):
    drv = QuanserHILDriver(
        voltpaq(enable_channels=(0,)), hil_module=fake, host_clock=fake.host_clock
    )
    real = fake.HIL.write_digital

    def refuse_high(self, channels, n, values):
        if values.any():
            raise HILError(-1005)
        return real(self, channels, n, values)

    monkeypatch.setattr(fake.HIL, "write_digital", refuse_high)
    with pytest.raises(DriverError, match="enabling the amplifier failed"):
        drv.start()
    assert not fake.card.watchdog_running
    assert not any(t.running for t in fake.card.tasks)
    drv.close()


def test_nothing_runs_on_the_card_until_the_first_read(fake):
    """The loop may take long between opening the driver and its first sample."""
    drv = QuanserHILDriver(VOLTPAQ, hil_module=fake, host_clock=fake.host_clock)
    fake.card.advance(1.0)  # ten watchdog timeouts, ten task buffers
    assert not fake.card.watchdog_expired
    m = drv.read()
    assert m.time_s == 0.0
    drv.write(0.0, 0.0)
    assert drv.read().time_s == pytest.approx(PERIOD)
    drv.close()


def test_open_failure_is_one_line_naming_the_card(fake):
    with pytest.raises(DriverError) as err:
        QuanserHILDriver(voltpaq(card_id="7"), hil_module=fake, host_clock=fake.host_clock)
    msg = str(err.value)
    assert "q8_usb #7" in msg and "could not be found" in msg and "\n" not in msg


def test_a_failing_setup_step_releases_the_card(fake):
    with pytest.raises(DriverError, match="do not exist on a card with 8 outputs"):
        # a Q8-USB has 8 analog outputs (the card says so)
        QuanserHILDriver(
            voltpaq(analog_channels=(0, 9)), hil_module=fake, host_clock=fake.host_clock
        )
    assert not fake.card.is_open
    QuanserHILDriver(
        VOLTPAQ, hil_module=fake, host_clock=fake.host_clock
    ).close()  # the card is free again


def test_missing_sdk_is_one_line(monkeypatch):
    if importlib.util.find_spec("quanser") is not None:
        pytest.skip("Quanser's SDK is installed here")
    monkeypatch.setitem(sys.modules, "quanser", None)  # and make sure it stays unimportable
    with pytest.raises(DriverError) as err:
        QuanserHILDriver(VOLTPAQ)
    msg = str(err.value)
    assert msg == MISSING_SDK
    assert "\n" not in msg and "Quanser SDK" in msg and "not on PyPI" in msg
    assert "--plant sim" in msg


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"card": voltpaq(watchdog_s=1e-3)}, "must be longer than one sample"),
        ({"card": VOLTPAQ, "period_s": 0.0}, "period_s"),
        ({"card": voltpaq(pitch_amplifier_gain=1.0)}, "pitch voltage limits .* DAC range"),
        ({"card": voltpaq(yaw_amplifier_gain=1.0)}, "yaw voltage limits .* DAC range"),
        ({"card": voltpaq(encoder_channels=(1, 1))}, "two distinct"),
        ({"card": voltpaq(enable_channels=(2, 2))}, "enable_channels"),
    ],
)
def test_bad_parameters_are_refused_before_touching_the_card(fake, kwargs, match):
    with pytest.raises(DriverError, match=match):
        QuanserHILDriver(hil_module=fake, **kwargs)
    assert fake.card.open_count == 0


# --- measurements ----------------------------------------------------------------------------


def test_counts_are_zeroed_at_rest_and_converted_to_angles(fake, driver):
    m = driver.read()
    assert m.pitch == pytest.approx(REST_PITCH_RAD) and m.yaw == 0.0  # power-on counts cleared
    assert fake.card.counts(0) == 0 and fake.card.counts(1) == 0
    driver.write(0.0, 0.0)
    fake.card.state = (0.0, 0.5, 0.0, 0.0)  # lift the nose to horizontal, turn 0.5 rad
    m = driver.read()
    # Quanser's wiring (K_EC_P = -2π/4096): nose up 40.5° makes the counts fall by 460.8
    assert fake.card.counts(0) == -461
    assert fake.card.counts(1) == round(0.5 * 8192 / (2 * math.pi))
    assert m.pitch == pytest.approx(0.0, abs=PITCH_LSB / 2)
    assert m.yaw == pytest.approx(0.5, abs=YAW_LSB / 2)
    assert m.pitch_rate > 0 and m.yaw_rate > 0  # filtered derivative of the jump


def test_reversed_encoder_wiring_is_a_calibration_sign():
    # both encoders wired opposite to Quanser's standard: the config's signs say so
    fake = FakeQuanserHardware(clock="manual", encoder_signs=(-1, -1))
    cal = EncoderCalibration(pitch_sign=1, yaw_sign=-1)
    drv = QuanserHILDriver(VOLTPAQ, calibration=cal, hil_module=fake, host_clock=fake.host_clock)
    drv.read()
    drv.write(0.0, 0.0)
    fake.card.state = (math.radians(-20.0), -1.0, 0.0, 0.0)
    m = drv.read()
    assert fake.card.counts(0) > 0 and fake.card.counts(1) > 0
    assert m.pitch == pytest.approx(math.radians(-20.0), abs=PITCH_LSB / 2)
    assert m.yaw == pytest.approx(-1.0, abs=YAW_LSB / 2)
    drv.close()


def test_time_is_the_cards_sample_clock(fake, driver):
    times = []
    for _ in range(5):
        m = driver.read()
        times.append(m.time_s)
        assert fake.card.time_s == pytest.approx(m.time_s)  # read blocked until that sample
        driver.write(0.0, 0.0)
    assert times == pytest.approx([k * PERIOD for k in range(5)])


def test_a_helicopter_at_rest_stays_there_at_zero_volts(fake, driver):
    for _ in range(200):
        m = driver.read()
        driver.write(0.0, 0.0)
    assert m.pitch == pytest.approx(REST_PITCH_RAD) and m.pitch_rate == 0.0


# --- outputs ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("asked", "applied"),
    [
        ((30.0, -20.0), (24.0, -15.0)),
        ((-30.0, 20.0), (-24.0, 15.0)),
        ((12.4, 3.0), (12.4, 3.0)),
        ((math.nan, math.nan), (0.0, 0.0)),
        ((math.inf, -math.inf), (24.0, -15.0)),
    ],
)
def test_voltages_are_clamped_to_the_rig_limits(fake, driver, asked, applied):
    assert driver.limits == RIG_LIMITS
    driver.read()
    assert driver.write(*asked) == pytest.approx(applied)
    assert fake.card.motor_volts == pytest.approx(applied)
    assert fake.card.outputs[:2] == pytest.approx(np.array(applied) / 3.0)  # DAC, amp ×3


def test_the_watchdog_is_reloaded_every_sample(fake, driver):
    for _ in range(300):
        driver.read()
        driver.write(5.0, 1.0)
    card = fake.card
    assert len(card.reload_times) == 300
    assert card.max_reload_gap_s() == pytest.approx(PERIOD)
    assert not card.watchdog_expired
    assert driver.stats()["watchdog_reloads"] == 300


def test_a_stalled_host_is_stopped_by_the_cards_watchdog():
    fake = FakeQuanserHardware(clock="manual", amp_enable_channel=0)
    drv = QuanserHILDriver(
        voltpaq(enable_channels=(0,)), hil_module=fake, host_clock=fake.host_clock
    )
    card = fake.card
    for _ in range(10):
        drv.read()
        drv.write(20.0, 10.0)
    t_last = card.time_s
    card.advance(0.15)  # the host hangs between samples for longer than the 0.1 s timeout
    assert card.watchdog_expired
    assert card.watchdog_expired_at == pytest.approx(t_last + 0.1)
    assert card.applied[-1] == pytest.approx((t_last + 0.1, 0.0, 0.0))  # zeroed by the card
    # a Q8-series card tristates the enable line, which floats high: the amplifier stays
    # enabled, and the card's 0 V on the analog outputs is what holds the motors at 0 V
    assert card.digital[0] is None and card.amplifier_enabled
    with pytest.raises(DriverError, match="the card's watchdog expired: outputs were zeroed"):
        drv.write(20.0, 10.0)
    assert card.motor_volts == (0.0, 0.0)
    drv.safe()  # the card holds 0 V in watchdog mode: nothing to report
    assert card.motor_volts == (0.0, 0.0)
    drv.close()
    assert not card.is_open and card.applied[-1][1:] == (0.0, 0.0) and card.digital[0] == 0


def test_the_fake_cards_clock_runs_while_the_host_computes():
    """Wall-clock card: time spent between reads counts (not only time blocked in a read)."""
    fake = FakeQuanserHardware()  # clock="wall", the default
    drv = QuanserHILDriver(VOLTPAQ, hil_module=fake, host_clock=fake.host_clock)
    for _ in range(5):
        drv.read()
        drv.write(5.0, 0.0)
    time.sleep(0.15)  # a host stuck in its own computation for longer than the 0.1 s timeout
    with pytest.raises(DriverError, match="watchdog expired"):
        drv.write(5.0, 0.0)
    assert fake.card.watchdog_expired  # the reload found it expired: no output was written
    drv.close()


def test_falling_behind_the_card_overflows_the_task_buffer(fake):
    drv = QuanserHILDriver(voltpaq(watchdog_s=1.0), hil_module=fake, host_clock=fake.host_clock)
    drv.read()
    drv.write(0.0, 0.0)
    fake.card.advance(0.2)  # 200 samples taken, the buffer holds 100
    with pytest.raises(DriverError, match="overflow"):
        drv.read()
    drv.close()


# --- safe and close --------------------------------------------------------------------------


def test_close_writes_zero_and_releases_everything(fake):
    drv = QuanserHILDriver(VOLTPAQ, hil_module=fake, host_clock=fake.host_clock)
    drv.read()
    drv.write(15.0, -8.0)
    card = fake.card
    drv.close()
    assert card.applied[-1][1:] == (0.0, 0.0)
    tail = card.call_names()[-7:]
    assert tail == [
        "write_analog",
        "task_stop",
        "watchdog_stop",
        "watchdog_clear",
        "write_analog",
        "task_delete",
        "close",
    ]
    assert not card.is_open and not card.watchdog_running
    assert not card.closed_with_tasks and not card.closed_with_watchdog_running
    n_calls = len(card.calls)
    drv.close()  # idempotent
    drv.safe()
    assert len(card.calls) == n_calls
    with pytest.raises(DriverError, match="closed"):
        drv.read()
    with pytest.raises(DriverError, match="closed"):
        drv.write(1.0, 1.0)
    QuanserHILDriver(
        VOLTPAQ, hil_module=fake, host_clock=fake.host_clock
    ).close()  # the card can be opened again


def test_safe_is_silent_only_when_the_card_is_gone(fake, driver, monkeypatch):
    driver.read()
    driver.write(10.0, 0.0)
    driver.safe()
    assert fake.card.motor_volts == (0.0, 0.0)

    def broken(self, *args):
        raise HILError(-1011)

    monkeypatch.setattr(fake.HIL, "write_analog", broken)
    with pytest.raises(DriverError, match="writing 0 V failed"):
        driver.safe()
    fake.card.is_open = False  # unplugged: nothing left to command
    driver.safe()
    driver.close()


# --- the fake itself follows the API's types ---------------------------------------------------


def test_the_fake_checks_buffer_types_like_the_documented_api(fake):
    card = fake.HIL("q8_usb", "0")
    chans = np.array([0, 1], dtype=np.uint32)
    with pytest.raises(TypeError):
        card.read_encoder(chans, 2, np.zeros(2, dtype=np.float64))  # counts are int32
    with pytest.raises(TypeError):
        card.write_analog(chans, 2, [0.0, 0.0])  # not a buffer
    with pytest.raises(TypeError):
        card.write_analog(np.array([0, 1], dtype=np.int64), 2, np.zeros(2))
    with pytest.raises(HILError):
        card.write_analog(chans, 2, np.zeros(1))  # too short
    with pytest.raises(HILError):
        card.write_analog(chans, 2, np.array([11.0, 0.0]))  # beyond the ±10 V DAC
    task = card.task_create_encoder_reader(10, chans, 2)
    card.task_start(task, Clock.HARDWARE_CLOCK_0, 1000.0, 5)
    with pytest.raises(TypeError):
        card.task_read_encoder(task, 1, np.zeros(2, dtype=np.int64))
    counts = np.zeros(2, dtype=np.int32)
    assert [card.task_read_encoder(task, 1, counts) for _ in range(6)] == [1, 1, 1, 1, 1, 0]
    card.task_stop(task)
    card.task_delete(task)
    card.close()


def test_the_fake_watchdog_follows_quanser_semantics(fake):
    card = fake.HIL("q8_usb", "0")
    chans = np.array([0, 1], dtype=np.uint32)
    all8 = np.arange(8, dtype=np.uint32)
    card.write_analog(chans, 2, np.array([2.0, 1.0]))
    card.watchdog_start(0.05)  # no expiration state: a Q8 leaves the outputs alone on expiry
    assert card.watchdog_reload() is True
    fake.card.advance(0.06)
    assert card.watchdog_is_expired() and card.watchdog_reload() is False
    assert fake.card.motor_volts == (6.0, 3.0)
    card.watchdog_stop()
    assert card.watchdog_is_expired()  # stopping does not clear
    card.watchdog_clear()
    # some outputs only: error 614 (Q8-series); non-zero / non-tristate states: 601 / 602
    card.watchdog_set_analog_expiration_state(chans, 2, np.zeros(2))
    with pytest.raises(HILError) as err:
        card.watchdog_start(0.05)
    assert err.value.error_code == -614
    with pytest.raises(HILError) as err:
        card.watchdog_set_analog_expiration_state(chans, 2, np.array([1.0, 0.0]))
    assert err.value.error_code == -601
    with pytest.raises(HILError) as err:
        card.watchdog_set_digital_expiration_state(all8, 8, np.zeros(8, dtype=np.int32))
    assert err.value.error_code == -602
    card.watchdog_set_analog_expiration_state(all8, 8, np.zeros(8))
    with pytest.raises(HILError) as err:  # analog complete, digital not
        card.watchdog_start(0.05)
    assert err.value.error_code == -614
    card.watchdog_set_digital_expiration_state(all8, 8, np.full(8, 2, dtype=np.int32))
    card.watchdog_start(0.05)
    fake.card.advance(0.06)
    assert fake.card.motor_volts == (0.0, 0.0)
    with pytest.raises(HILError):  # refused in watchdog mode ("will not succeed")
        card.write_analog(chans, 2, np.array([2.0, 1.0]))
    assert fake.card.motor_volts == (0.0, 0.0) and fake.card.refused_io == 1
    card.watchdog_stop()
    card.watchdog_clear()
    card.write_analog(chans, 2, np.array([2.0, 1.0]))
    assert fake.card.motor_volts == (6.0, 3.0)
    assert card.INFINITE == 0x7FFFFFFF
    card.close()


# --- closed loop ---------------------------------------------------------------------------


def test_a_closed_loop_run_on_the_fake_card():
    fake = FakeQuanserHardware(clock="manual")  # as fast as the host can (not real time)
    drv = QuanserHILDriver(VOLTPAQ, hil_module=fake, host_clock=fake.host_clock)
    cfg = config.load(overrides={"run.duration_s": 3.0, "run.x0": [REST_PITCH_RAD, 0, 0, 0]})
    result = run_experiment(cfg, driver=drv)
    card = fake.card
    assert result.status == "completed", result.reason
    assert len(result.samples) == 3000
    assert result.column("pitch")[0] == pytest.approx(REST_PITCH_RAD)  # starts on the stop
    applied = np.array(card.applied)
    assert np.all(np.abs(applied[:, 1]) <= 24.0 + 1e-9)
    assert np.all(np.abs(applied[:, 2]) <= 15.0 + 1e-9)
    assert np.abs(applied[:, 1]).max() == pytest.approx(24.0)  # lifting off saturates
    assert tuple(applied[-1, 1:]) == (0.0, 0.0)  # safe() at the end of the run
    assert len(card.reload_times) == 3000 and card.max_reload_gap_s() == pytest.approx(PERIOD)
    assert not card.watchdog_expired and not card.refused_io
    # tracking from rest: e(0) = -0.71 rad; measured max |e| after 2.5 s ≈ 0.9 mrad (pitch)
    # and 0.5 mrad (yaw), i.e. within about one encoder count
    late = result.column("time_s") >= 2.5
    assert np.abs(result.column("e_pitch")[late]).max() < 5e-3
    assert np.abs(result.column("e_yaw")[late]).max() < 5e-3
    drv.close()
    assert not card.is_open


# --- the card is the clock ---------------------------------------------------------------------


#: Up to two reruns: a 4 s real-time run here once missed 147 deadlines (over the budget of
#: 100) to the VM's own stalls (2026-12-24); a loop the card does not pace drifts in every run.
@pytest.mark.flaky(reruns=2)
@pytest.mark.parametrize("ppm", [1000.0, -1000.0])
def test_the_card_alone_paces_the_loop_whatever_its_crystal(ppm, monkeypatch):
    """A card 1000 ppm fast or slow (the phase between its clock and the host's walks a whole
    period per second: ten times a real crystal's drift, so 4 s show four whole slips): the run
    completes, the host's pacer never runs, and every sample the loop acts on is the newest or
    the one before it (no more than one sample old). Before the card was the pacer, the -1000 ppm run
    tripped its miss budget within a second or two."""
    from heli_service.run.realtime import Pacer

    def no_host_pacer(self, k):
        raise AssertionError("the host's pacer ran beside the card's clock")

    monkeypatch.setattr(Pacer, "wait", no_host_pacer)
    fake = FakeQuanserHardware(clock_ppm=ppm)  # wall clock: the card samples in real time
    drv = QuanserHILDriver(VOLTPAQ, hil_module=fake, host_clock=fake.host_clock)
    cfg = config.load(
        overrides={
            "run.duration_s": 4.0,
            "run.realtime": True,
            "run.x0": [REST_PITCH_RAD, 0, 0, 0],
        }
    )
    result = run_experiment(cfg, driver=drv)
    drv.close()
    assert result.status == "completed", result.reason
    assert result.deadline_misses <= cfg.safety.deadline_miss_budget
    reads = {
        args["first"]: args["waiting"]
        for name, args in fake.card.calls
        if name == "task_read_encoder"
    }
    used = np.rint(result.column("time_s") / PERIOD).astype(int)  # the card's sample indices
    assert max(reads[k] for k in used) <= 1
    assert np.all(np.diff(used) >= 1)  # in order, each once
    # the lateness recorded is the card's: how long each sample had waited (< 1 period)
    assert result.column("lateness_s").max() < PERIOD


def test_a_sample_whose_successor_waits_is_read_past():
    """A host that stalls 30 ms mid-run finds 30 samples waiting: it acts on the newest, and
    the ones it read past count as missed samples."""
    fake = FakeQuanserHardware()
    drv = QuanserHILDriver(voltpaq(watchdog_s=1.0), hil_module=fake, host_clock=fake.host_clock)
    for _ in range(20):
        drv.read()
        drv.write(0.0, 0.0)
    time.sleep(0.03)
    m = drv.read()
    read = [args for name, args in fake.card.calls if name == "task_read_encoder"][-1]
    # the newest, or the one before if another came while it was read (no more than one old)
    assert read["waiting"] <= 1 and m.time_s == pytest.approx(read["first"] * PERIOD)
    assert 25 <= drv.stale_samples <= 40 and drv.sample_age_s < PERIOD
    assert drv.stats()["stale_samples"] == drv.stale_samples
    drv.close()


# --- a teardown that cannot write 0 V ------------------------------------------------------------


def refusing_final_zero(monkeypatch, fake: FakeQuanserHardware) -> FakeQuanserHardware:
    """``fake`` with a DAC link that fails every 0 V write while the watchdog is armed (the
    run's final write): as a USB transfer that fails at the end of a run would."""
    base = fake.HIL.write_analog

    def write_analog(self, channels, num_channels, buffer):
        card = fake.card
        if (
            card.watchdog_running
            and not card.watchdog_expired
            and not np.any(buffer[:num_channels])
        ):
            card.calls.append(("write_analog refused", {}))
            raise HILError(ERR_TRANSFER_FAILED)
        return base(self, channels, num_channels, buffer)

    monkeypatch.setattr(fake.HIL, "write_analog", write_analog)
    return fake


def test_a_refused_final_zero_lets_the_cards_watchdog_zero_the_outputs(tmp_path, monkeypatch):
    """`heli run --plant quanser` whose final 0 V write fails: exit 1, one line saying the
    card's watchdog zeroed the outputs; the watchdog expired before anything stopped it; after
    the expiry nothing but 0 V and the enable line low was written; the task was stopped and
    deleted and the card closed."""
    fakes: list[FakeQuanserHardware] = []

    def make():
        fakes.append(refusing_final_zero(monkeypatch, FakeQuanserHardware(amp_enable_channel=0)))
        return fakes[-1]

    use_fake_sdk(monkeypatch, make)
    cfg_file = tmp_path / "rig.toml"
    cfg_file.write_text(
        "[plant.quanser]\npitch_amplifier_gain = 3.0\nyaw_amplifier_gain = 3.0\n"
        "enable_channels = [0]\n"
    )
    args = ["run", "--plant", "quanser", "--yes", "--config", str(cfg_file)]
    done = CliRunner().invoke(app, [*args, "--duration", "0.3", "--no-record"])
    assert done.exit_code == 1, done.output
    errors = [line for line in done.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, done.output
    assert "writing 0 V failed" in errors[0]
    assert "the card zeroed the outputs by its watchdog" in errors[0]
    card = fakes[0].card
    names = card.call_names()
    expired = names.index("watchdog_expired")
    assert names.index("write_analog refused") < expired < names.index("watchdog_stop")
    after = card.calls[expired:]
    assert all(not any(a["volts"]) for n, a in after if n == "write_analog")  # only 0 V
    assert all(a["values"] == [0] for n, a in after if n == "write_digital")  # enable low
    tail = [n for n in names[expired:] if n in ("task_stop", "task_delete", "close")]
    assert tail == ["task_stop", "task_delete", "close"] and names[-1] == "close"
    assert card.motor_volts == (0.0, 0.0) and card.digital[0] == 0 and not card.is_open
    assert not card.closed_with_tasks and not card.closed_with_watchdog_running
    # from the expiry on, the motors never saw a voltage again
    assert all(volts == (0.0, 0.0) for t, *volts in card.applied if t >= card.watchdog_expired_at)


def test_a_loop_whose_safe_fails_still_closes_its_plant(monkeypatch):
    """The loop's teardown reaches close() whatever safe() raised (it was skipped)."""
    from heli_service.run import loop

    class Plant:
        kind, closed = "quanser", False

        def safe(self):
            raise DriverError("writing 0 V failed: the card's watchdog zeroed the outputs")

        def close(self):
            Plant.closed = True

    assert "watchdog zeroed" in loop.teardown(Plant(), close=True) and Plant.closed


def test_a_close_on_a_card_without_watchdog_clear_is_clean(monkeypatch):
    """599 (watchdog_clear not supported) is tolerated at close as at open."""
    fake = FakeQuanserHardware()

    def no_clear(self):
        fake.card.calls.append(("watchdog_clear", {}))
        raise HILError(ERR_WATCHDOG_CLEAR)

    monkeypatch.setattr(fake.HIL, "watchdog_clear", no_clear)
    drv = QuanserHILDriver(VOLTPAQ, hil_module=fake, host_clock=fake.host_clock)
    drv.read()
    drv.write(3.0, 1.0)
    drv.close()  # no error
    assert fake.card.call_names().count("watchdog_clear") == 2 and not fake.card.is_open


def test_reads_after_an_expiry_are_refused_until_cleared():
    fake = FakeQuanserHardware(clock="manual")
    drv = QuanserHILDriver(VOLTPAQ, hil_module=fake, host_clock=fake.host_clock)
    drv.read()
    drv.write(2.0, 0.0)
    fake.card.advance(0.15)
    with pytest.raises(DriverError, match="the card's watchdog expired"):
        drv.read()
    assert fake.card.refused_io == 1
    drv.close()


# --- card types ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("card_type", "options", "expiry", "enable_after_expiry"),
    [
        # Quanser's Q8-USB options; LOW refused (602, the fake's Q8 rule): tristate, floats high
        ("q8_usb", "update_rate=normal;decimation=1", DigitalExpiry.TRISTATE, None),
        ("q8", None, DigitalExpiry.TRISTATE, None),  # Q8-series: tristate only, never LOW asked
        # Quanser's Q2-USB models: their options, LOW on expiry
        ("q2_usb", "d0=digital;d1=digital;led=auto;update_rate=normal", DigitalExpiry.LOW, 0),
        ("qpid_e", None, DigitalExpiry.LOW, 0),  # the card's default options: none sent
    ],
)
def test_each_card_type_gets_its_own_options_and_expiration_state(
    card_type, options, expiry, enable_after_expiry
):
    fake = FakeQuanserHardware(card_type, clock="manual", amp_enable_channel=0)
    drv = QuanserHILDriver(
        voltpaq(card_type=card_type, enable_channels=(0,)),
        hil_module=fake,
        host_clock=fake.host_clock,
    )
    card = fake.card
    sent = [a["options"] for n, a in card.calls if n == "set_card_specific_options"]
    assert sent == ([] if options is None else [options])
    asked = [a["states"][0] for n, a in card.calls if n == "watchdog_set_digital_expiration_state"]
    assert asked[-1] == (DigitalState.LOW if expiry is DigitalExpiry.LOW else DigitalState.TRISTATE)
    assert (DigitalState.LOW in asked) is (card_type != "q8")
    assert drv.digital_expiry is expiry and drv.stats()["digital_expiry"] == expiry.value
    for _ in range(5):
        drv.read()
        drv.write(6.0, 3.0)
    card.advance(0.15)  # the host stalls: the card's watchdog expires
    assert card.watchdog_expired and card.motor_volts == (0.0, 0.0)
    assert card.digital[0] == enable_after_expiry
    assert card.amplifier_enabled is (enable_after_expiry is None)
    drv.close()
    assert card.digital[0] == 0 and card.motor_volts == (0.0, 0.0)


def test_an_unknown_card_type_is_refused_naming_the_known_ones():
    with pytest.raises(DriverError) as refused:
        QuanserHILDriver(voltpaq(card_type="q9_usb"), hil_module=FakeQuanserHardware())
    assert str(refused.value) == (
        "plant.quanser.card_type 'q9_usb' is not a card this driver knows (q8_usb, q8, q2_usb,"
        " qpid_e); use one of them, or add the card to drivers/quanser.py's CARDS with its"
        " documented options and watchdog rule"
    )
