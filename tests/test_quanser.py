"""drivers.quanser.QuanserHILDriver against tests/fake_quanser.py (a fake of Quanser's HIL API)."""

from __future__ import annotations

import importlib.util
import math
import sys

import numpy as np
import pytest

from drivers.base import RIG_LIMITS
from drivers.calibration import PITCH_REST_RAD, EncoderCalibration
from drivers.quanser import MISSING_SDK, QuanserCard, QuanserHILDriver
from heli_service import config
from heli_service.errors import DriverError
from heli_service.run.loop import run_experiment
from tests.fake_quanser import Clock, FakeQuanserHardware, HILError

PERIOD = 1e-3
PITCH_LSB = 2 * math.pi / 4096
YAW_LSB = 2 * math.pi / 8192


@pytest.fixture()
def fake() -> FakeQuanserHardware:
    return FakeQuanserHardware()


@pytest.fixture()
def driver(fake: FakeQuanserHardware):
    drv = QuanserHILDriver(hil_module=fake)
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
        "set_encoder_counts",
        "watchdog_set_analog_expiration_state",
        "task_create_encoder_reader",
        "task_read_encoder",
    )
    fake.HIL = type("SpyHIL", (base,), {n: wrap(n) for n in names})
    return seen


# --- opening ---------------------------------------------------------------------------------


def test_open_makes_the_documented_calls_in_order(fake):
    seen = spy_dtypes(fake)
    drv = QuanserHILDriver(hil_module=fake)
    card = fake.card
    # configured, but neither the watchdog nor the task runs before the first sample
    assert card.call_names() == [
        "open",
        "write_analog",
        "set_encoder_counts",
        "watchdog_set_analog_expiration_state",
        "task_create_encoder_reader",
    ]
    calls = dict(card.calls)
    assert calls["open"] == {"card_type": "q8_usb", "card_identifier": "0"}
    assert calls["write_analog"] == {"channels": [0, 1], "volts": [0.0, 0.0]}
    assert calls["set_encoder_counts"] == {"channels": [0, 1], "counts": [0, 0]}
    assert calls["watchdog_set_analog_expiration_state"] == {
        "channels": [0, 1],
        "volts": [0.0, 0.0],
    }
    assert calls["task_create_encoder_reader"]["channels"] == [0, 1]
    assert calls["task_create_encoder_reader"]["samples_in_buffer"] >= 1000 / 10

    drv.read()
    names = card.call_names()
    assert names[5:7] == ["watchdog_start", "task_start"]
    calls = dict(card.calls)
    assert calls["watchdog_start"] == {"timeout": 0.1}
    assert calls["task_start"] == {
        "clock": Clock.HARDWARE_CLOCK_0,
        "frequency": 1000.0,
        "num_samples": fake.HIL.INFINITE,
    }
    assert card.expiration_set_before_start
    drv.write(1.0, 1.0)
    assert dict(seen) == {
        "write_analog": ("uint32", "float64"),
        "set_encoder_counts": ("uint32", "int32"),
        "watchdog_set_analog_expiration_state": ("uint32", "float64"),
        "task_create_encoder_reader": ("uint32",),
        "task_read_encoder": ("int32",),
    }
    drv.close()


def test_nothing_runs_on_the_card_until_the_first_read(fake):
    """The loop may take long between opening the driver and its first sample."""
    drv = QuanserHILDriver(hil_module=fake)
    fake.card.advance(1.0)  # ten watchdog timeouts, ten task buffers
    assert not fake.card.watchdog_expired
    m = drv.read()
    assert m.time_s == 0.0
    drv.write(0.0, 0.0)
    assert drv.read().time_s == pytest.approx(PERIOD)
    drv.close()


def test_open_failure_is_one_line_naming_the_card(fake):
    with pytest.raises(DriverError) as err:
        QuanserHILDriver(QuanserCard(card_id="7"), hil_module=fake)
    msg = str(err.value)
    assert "q8_usb #7" in msg and "could not be found" in msg and "\n" not in msg


def test_a_failing_setup_step_releases_the_card(fake):
    with pytest.raises(DriverError, match="writing 0 V failed"):
        # a Q8-USB has 8 outputs
        QuanserHILDriver(QuanserCard(analog_channels=(0, 9)), hil_module=fake)
    assert not fake.card.is_open
    QuanserHILDriver(hil_module=fake).close()  # the card is free again


def test_missing_sdk_is_one_line(monkeypatch):
    if importlib.util.find_spec("quanser") is not None:
        pytest.skip("Quanser's SDK is installed here")
    monkeypatch.setitem(sys.modules, "quanser", None)  # and make sure it stays unimportable
    with pytest.raises(DriverError) as err:
        QuanserHILDriver()
    msg = str(err.value)
    assert msg == MISSING_SDK
    assert "\n" not in msg and "Quanser SDK" in msg and "not on PyPI" in msg
    assert "--plant sim" in msg


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"card": QuanserCard(watchdog_s=1e-3)}, "must be longer than one sample"),
        ({"period_s": 0.0}, "period_s"),
        ({"card": QuanserCard(amplifier_gain=1.0)}, "DAC range"),
        ({"card": QuanserCard(encoder_channels=(1, 1))}, "two distinct"),
    ],
)
def test_bad_parameters_are_refused_before_touching_the_card(fake, kwargs, match):
    with pytest.raises(DriverError, match=match):
        QuanserHILDriver(hil_module=fake, **kwargs)
    assert fake.card.open_count == 0


# --- measurements ----------------------------------------------------------------------------


def test_counts_are_zeroed_at_rest_and_converted_to_angles(fake, driver):
    m = driver.read()
    assert m.pitch == pytest.approx(PITCH_REST_RAD) and m.yaw == 0.0  # power-on counts cleared
    assert fake.card.counts(0) == 0 and fake.card.counts(1) == 0
    driver.write(0.0, 0.0)
    fake.card.state = (0.0, 0.5, 0.0, 0.0)  # lift the nose to horizontal, turn 0.5 rad
    m = driver.read()
    assert fake.card.counts(0) == round(40.5 / 360 * 4096)  # nose up: counts up (sign +1)
    assert m.pitch == pytest.approx(0.0, abs=PITCH_LSB / 2)
    assert m.yaw == pytest.approx(0.5, abs=YAW_LSB / 2)
    assert m.pitch_rate > 0 and m.yaw_rate > 0  # filtered derivative of the jump


def test_reversed_encoder_wiring_is_a_calibration_sign():
    cal = EncoderCalibration(pitch_sign=-1, yaw_sign=-1)
    fake = FakeQuanserHardware(calibration=cal)
    drv = QuanserHILDriver(calibration=cal, hil_module=fake)
    drv.read()
    drv.write(0.0, 0.0)
    fake.card.state = (math.radians(-20.0), -1.0, 0.0, 0.0)
    m = drv.read()
    assert fake.card.counts(0) < 0 and fake.card.counts(1) > 0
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
    assert m.pitch == pytest.approx(PITCH_REST_RAD) and m.pitch_rate == 0.0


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


@pytest.mark.parametrize("write_when_expired", ["ignore", "error"])
def test_a_stalled_host_is_stopped_by_the_cards_watchdog(write_when_expired):
    fake = FakeQuanserHardware(write_when_expired=write_when_expired)
    drv = QuanserHILDriver(hil_module=fake)
    card = fake.card
    for _ in range(10):
        drv.read()
        drv.write(20.0, 10.0)
    t_last = card.time_s
    card.advance(0.15)  # the host hangs between samples for longer than the 0.1 s timeout
    assert card.watchdog_expired
    assert card.watchdog_expired_at == pytest.approx(t_last + 0.1)
    assert card.applied[-1] == pytest.approx((t_last + 0.1, 0.0, 0.0))  # zeroed by the card
    with pytest.raises(DriverError, match="the card's watchdog expired: outputs were zeroed"):
        drv.write(20.0, 10.0)
    assert card.motor_volts == (0.0, 0.0)
    drv.safe()  # the card holds 0 V in watchdog mode: nothing to report
    assert card.motor_volts == (0.0, 0.0)
    drv.close()
    assert not card.is_open and card.applied[-1][1:] == (0.0, 0.0)


def test_falling_behind_the_card_overflows_the_task_buffer(fake):
    drv = QuanserHILDriver(QuanserCard(watchdog_s=1.0), hil_module=fake)
    drv.read()
    drv.write(0.0, 0.0)
    fake.card.advance(0.2)  # 200 samples taken, the buffer holds 100
    with pytest.raises(DriverError, match="overflow"):
        drv.read()
    drv.close()


# --- safe and close --------------------------------------------------------------------------


def test_close_writes_zero_and_releases_everything(fake):
    drv = QuanserHILDriver(hil_module=fake)
    drv.read()
    drv.write(15.0, -8.0)
    card = fake.card
    drv.close()
    assert card.applied[-1][1:] == (0.0, 0.0)
    tail = card.call_names()[-7:]
    assert tail == [
        "write_analog",
        "task_stop",
        "task_delete",
        "watchdog_stop",
        "watchdog_clear",
        "write_analog",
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
    QuanserHILDriver(hil_module=fake).close()  # the card can be opened again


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
    card.write_analog(chans, 2, np.array([2.0, 1.0]))
    card.watchdog_start(0.05)  # no expiration state: a Q8 leaves the outputs alone on expiry
    assert card.watchdog_reload() is True
    fake.card.advance(0.06)
    assert card.watchdog_is_expired() and card.watchdog_reload() is False
    assert fake.card.motor_volts == (6.0, 3.0)
    card.watchdog_stop()
    assert card.watchdog_is_expired()  # stopping does not clear
    card.watchdog_clear()
    card.watchdog_set_analog_expiration_state(chans, 2, np.zeros(2))
    card.watchdog_start(0.05)
    fake.card.advance(0.06)
    assert fake.card.motor_volts == (0.0, 0.0)
    card.write_analog(chans, 2, np.array([2.0, 1.0]))  # ignored in watchdog mode
    assert fake.card.motor_volts == (0.0, 0.0) and len(fake.card.ignored_writes) == 1
    card.watchdog_clear()
    card.write_analog(chans, 2, np.array([2.0, 1.0]))
    assert fake.card.motor_volts == (6.0, 3.0)
    card.close()


# --- closed loop ---------------------------------------------------------------------------


def test_a_closed_loop_run_on_the_fake_card():
    fake = FakeQuanserHardware()
    drv = QuanserHILDriver(hil_module=fake)
    cfg = config.load(overrides={"run.duration_s": 3.0, "run.x0": [PITCH_REST_RAD, 0, 0, 0]})
    result = run_experiment(cfg, driver=drv)
    card = fake.card
    assert result.status == "completed", result.reason
    assert len(result.samples) == 3000
    assert result.column("pitch")[0] == pytest.approx(PITCH_REST_RAD)  # starts on the stop
    applied = np.array(card.applied)
    assert np.all(np.abs(applied[:, 1]) <= 24.0 + 1e-9)
    assert np.all(np.abs(applied[:, 2]) <= 15.0 + 1e-9)
    assert np.abs(applied[:, 1]).max() == pytest.approx(24.0)  # lifting off saturates
    assert tuple(applied[-1, 1:]) == (0.0, 0.0)  # safe() at the end of the run
    assert len(card.reload_times) == 3000 and card.max_reload_gap_s() == pytest.approx(PERIOD)
    assert not card.watchdog_expired and not card.ignored_writes
    # tracking from rest: e(0) = -0.71 rad; measured max |e| after 2.5 s ≈ 0.9 mrad (pitch)
    # and 0.5 mrad (yaw), i.e. within about one encoder count
    late = result.column("time_s") >= 2.5
    assert np.abs(result.column("e_pitch")[late]).max() < 5e-3
    assert np.abs(result.column("e_yaw")[late]).max() < 5e-3
    drv.close()
    assert not card.is_open
