"""The sample loop's parts and its exits: rows by name, blocks to taps, saturation events,
stop / e-stop / reference requests and driver faults, all as typed events."""

from __future__ import annotations

import itertools
import threading
import time

import numpy as np
import pytest

from drivers.base import Measurement
from drivers.sim import SimPlant
from heli_service import config
from heli_service.core.controller import ControlOutput
from heli_service.core.kernels.layout import OWN_SIGNALS
from heli_service.core.reference import Hold, RefSample, Sine, Steps
from heli_service.errors import DriverError
from heli_service.run.loop import BlockFeeder, EventLog, RunControl, SaturationWatch, run_experiment
from heli_service.run.plant import open_plant
from heli_service.run.result import Event, funnel_counts
from heli_service.schema import COLUMN, NAMES, EventKind, Status, sample_row


class RecordingTap:
    """Keeps everything the loop hands over, and can act on a chosen sample."""

    def __init__(self, at_sample=None) -> None:
        self.blocks: list[np.ndarray] = []
        self.events: list[Event] = []
        self.rows = 0
        self.closed = None
        self.at_sample = at_sample

    def on_start(self, run) -> None:
        self.info = run

    def on_sample(self, row) -> None:
        self.rows += 1
        if self.at_sample is not None:
            self.at_sample(self.rows, row)

    def on_block(self, rows) -> None:
        self.blocks.append(rows.copy())

    def on_event(self, event) -> None:
        self.events.append(event)

    def close(self, result) -> None:
        self.closed = result


def test_sample_row_puts_every_signal_in_its_named_column():
    counter = itertools.count(1.0)
    m = Measurement(*(next(counter) for _ in Measurement._fields))
    ref = RefSample(*(next(counter) for _ in RefSample._fields))
    out = ControlOutput(*(next(counter) for _ in ControlOutput._fields[:-2]), (), False)
    applied = (next(counter), next(counter))
    limit = (next(counter), next(counter))
    step, time_s, period, compute, late = (next(counter) for _ in range(5))
    own = tuple(next(counter) for _ in OWN_SIGNALS)
    row = sample_row(int(step), time_s, m, ref, out, applied, limit, period, compute, late, own)

    expected = {
        "step": step,
        "time_s": time_s,
        "u_pitch": applied[0],  # what the driver applied, not the controller's sat(v)
        "u_yaw": applied[1],
        "u_limit_pitch": limit[0],
        "u_limit_yaw": limit[1],
        "period_s": period,
        "compute_s": compute,
        "lateness_s": late,
        **dict(zip(OWN_SIGNALS, own, strict=True)),  # a plug-in's own signals
    }
    for name in NAMES:
        if name in expected:
            continue
        if name.endswith("_ref"):
            expected[name] = getattr(ref, name.removesuffix("_ref"))
        elif name in Measurement._fields:
            expected[name] = getattr(m, name)
        else:
            expected[name] = getattr(out, name)
    assert len(row) == len(NAMES)
    assert {name: row[COLUMN[name]] for name in NAMES} == expected


@pytest.mark.parametrize("block", [0, 3, 7])
def test_block_feeder_hands_every_row_once_in_order(block):
    rows = np.arange(50.0 * 2).reshape(50, 2)
    tap = RecordingTap()
    feeder = BlockFeeder([tap], EventLog([tap]), rows, block, every_s=0.0)
    for done in range(1, 51):
        feeder.after(done)
        if block:
            assert done - feeder.sent < block
    feeder.flush(50)
    assert np.array_equal(np.concatenate(tap.blocks), rows)
    if block:
        assert all(len(b) == block for b in tap.blocks[:-1])
    else:  # by time: only at whole thousands of rows, so here once, at the end
        assert len(tap.blocks) == 1


def test_an_event_a_tap_tells_from_a_block_reaches_every_tap_at_once():
    """A tap that finds something out when handed a block (a recorder lost) returns an event;
    the feeder logs it then, to every tap, not at the end of the run."""
    lost = Event(3, 0.003, EventKind.RECORDER, "recording lost", {"error": "stalled"})

    class Telling(RecordingTap):
        def on_block(self, rows):
            super().on_block(rows)
            return lost if len(self.blocks) == 2 else None

    teller, other = Telling(), RecordingTap()
    log = EventLog([teller, other])
    feeder = BlockFeeder([teller, other], log, np.zeros((10, 2)), 2, every_s=0.0)
    feeder.after(2)
    assert log.events == [] and other.events == []
    feeder.after(4)
    assert log.events == [lost] and other.events == [lost] and teller.events == [lost]
    feeder.after(10)
    assert log.events == [lost]


def test_saturation_watch_logs_onsets_at_most_once_per_quiet_time():
    log = EventLog([])
    watch = SaturationWatch(log, quiet_s=1.0)
    # (time [s], v, u): saturated at 0.1, leaves, again at 0.5 (quiet), again at 1.2 (logged)
    for step, (t, v, u) in enumerate(
        [
            (0.0, 1, 1),
            (0.1, 30, 24),
            (0.2, 30, 24),
            (0.3, 1, 1),
            (0.5, 30, 24),
            (0.6, 1, 1),
            (1.2, -30, -24),
        ]
    ):
        watch.check(step, t, 0.0, 0.0, v, u)  # pitch never saturates
    assert [(e.time_s, e.kind, e.data["axis"], e.data["u"]) for e in log.events] == [
        (0.1, EventKind.SATURATION, "yaw", 24),
        (1.2, EventKind.SATURATION, "yaw", -24),
    ]


def sim_config(**overrides):
    return config.load(overrides={"run.duration_s": 0.5, "recording.enabled": False, **overrides})


def test_events_are_typed_from_start_to_stop():
    tap = RecordingTap()
    result = run_experiment(sim_config(**{"controller.funnel_policy": "clamp"}), taps=[tap])
    assert tap.events == result.events
    assert all(isinstance(e.kind, EventKind) for e in result.events)
    first, last = result.events[0], result.events[-1]
    assert first.kind is EventKind.RUN_STARTED
    assert first.data == {"variant": "ppc", "plant": "sim", "duration_s": 0.5, "rate_hz": 1000.0}
    assert last.kind is EventKind.RUN_STOPPED
    assert last.data == {
        "status": "completed",
        "reason": "",
        "samples": 500,
        "deadline_misses": 0,
    }
    assert result.status is Status.COMPLETED
    # the metrics count the funnel events the run logged
    pitch, yaw = funnel_counts(result.events)
    assert (result.metrics["pitch"]["funnel_events"], result.metrics["yaw"]["funnel_events"]) == (
        pitch,
        yaw,
    )


def test_taps_get_every_row_once_and_the_result_at_close():
    tap = RecordingTap()
    result = run_experiment(sim_config(**{"recording.block_samples": 64}), taps=[tap])
    assert tap.rows == len(result.samples) == 500
    assert np.array_equal(np.concatenate(tap.blocks), result.samples, equal_nan=True)
    assert tap.closed is result


def test_stop_ends_gracefully_and_estop_logs_a_last_sample_at_zero_volts():
    control = RunControl()
    tap = RecordingTap(at_sample=lambda n, row: n == 100 and control.stop("enough"))
    stopped = run_experiment(sim_config(), taps=[tap], control=control)
    assert (stopped.status, stopped.reason, len(stopped.samples)) == (Status.STOPPED, "enough", 100)

    control = RunControl()
    tap = RecordingTap(at_sample=lambda n, row: n == 100 and control.estop("button"))
    estopped = run_experiment(sim_config(), taps=[tap], control=control)
    assert (estopped.status, len(estopped.samples)) == (Status.ESTOPPED, 101)
    assert estopped.column("u_pitch")[-1] == 0.0 and estopped.column("u_yaw")[-1] == 0.0
    assert estopped.column("u_pitch")[-2] != 0.0
    assert [e.kind for e in estopped.events][-2:] == [EventKind.ESTOP, EventKind.RUN_STOPPED]


def test_a_reference_request_takes_effect_at_the_next_sample():
    """From the next sample on the run blends into the new reference, and holds it exactly
    once the blend is over."""
    control = RunControl()
    hold = Hold(0.1, -0.2)
    tap = RecordingTap(at_sample=lambda n, row: n == 200 and control.set_reference(hold))
    result = run_experiment(sim_config(**{"run.duration_s": 2.0}), taps=[tap], control=control)
    (changed,) = [e for e in result.events if e.kind is EventKind.REFERENCE]
    assert changed.step == 200 and "blended in over" in changed.message
    blend_s = float(changed.message.rsplit("over ", 1)[1].split(" s")[0])
    after = round(200 + blend_s * 1000) + 1
    assert result.column("pitch_ref")[after:].tolist() == [0.1] * (2000 - after)
    assert result.column("yaw_ref")[after:].tolist() == [-0.2] * (2000 - after)
    # the blend starts where the old reference was: sample 200 is the sine's, nearly
    sine = config.load().reference.build()
    assert result.column("pitch_ref")[200] == pytest.approx(sine.at(0.2).pitch, abs=1e-6)


@pytest.mark.parametrize(
    "new",
    [
        Hold(0.1, -0.2),
        Sine(0.1, 0.15, 2.0),
        Steps((1.5,), (0.2,), (0.3,), 0.8),
    ],
    ids=["hold", "sine", "steps"],
)
def test_a_reference_change_mid_run_is_bumpless(new):
    """The paper's run, its reference changed at t = 1 s (after it settled): no sample's
    reference jumps, its rate and acceleration (finite differences of the recorded reference)
    stay within the documented figure (the two references' own peaks plus the blend's, which
    is at most half of what the rig can give), and the run saturates nowhere the same run
    without the change does not (before: the reference jumped in one sample and saturated)."""
    from heli_service.run.safety import REFERENCE_SHARE, rig_capacity

    control = RunControl()
    tap = RecordingTap(at_sample=lambda n, row: n == 1000 and control.set_reference(new))
    cfg = sim_config(**{"run.duration_s": 4.0})
    changed = run_experiment(cfg, taps=[tap], control=control)
    same = run_experiment(cfg, taps=[RecordingTap()])
    period = 1.0 / cfg.run.rate_hz
    old = cfg.reference.build()
    capacity = rig_capacity(cfg)
    for axis in ("pitch", "yaw"):
        ref = changed.column(f"{axis}_ref")
        rate = np.diff(ref) / period
        accel = np.diff(ref, 2) / period**2
        own = [
            np.abs([getattr(r.at(k * period), f"{axis}_rate") for k in range(4000)]).max()
            for r in (old, new)
        ]
        own_acc = [
            np.abs([getattr(r.at(k * period), f"{axis}_acc") for k in range(4000)]).max()
            for r in (old, new)
        ]
        max_rate = sum(own) + REFERENCE_SHARE * capacity[axis][0]
        max_accel = sum(own_acc) + REFERENCE_SHARE * capacity[axis][1]
        assert np.abs(rate).max() <= max_rate * 1.01, axis
        assert np.abs(accel).max() <= max_accel * 1.01, axis
    late = changed.column("time_s") >= 1.0

    def saturated(run):
        pitch = run.column("v_pitch") != run.column("u_pitch")
        return pitch | (run.column("v_yaw") != run.column("u_yaw"))

    assert not np.any(saturated(changed)[late] & ~saturated(same)[late])


class SlowHold(Hold):
    """A hold whose encoding takes ``slow_s``: a stand-in for a long reference's switch."""

    slow_s = 3e-3

    def encoded(self) -> np.ndarray:
        time.sleep(self.slow_s)
        return super().encoded()


def test_a_reference_switch_is_done_after_the_write_and_its_time_is_counted():
    """The switch (encoding, its event) falls in the sample's slack after the voltages are
    written, never between a wake-up and the write; a slow one shows as the next sample's
    lateness, not as a delay no column holds."""
    control = RunControl()
    tap = RecordingTap(
        at_sample=lambda n, row: n == 200 and control.set_reference(SlowHold(0.1, -0.2))
    )
    cfg = sim_config(**{"run.realtime": True, "safety.deadline_miss_budget": 1000000})
    result = run_experiment(cfg, taps=[tap], control=control)
    late = result.column("lateness_s") + result.column("compute_s")
    assert late[200] >= SlowHold.slow_s - 1e-3  # the first sample after the switch: late
    (changed,) = [e for e in result.events if e.kind is EventKind.REFERENCE]
    assert changed.step == 200 and changed.time_s == result.column("time_s")[199]


class FirstSlowHold(Hold):
    """A hold whose first evaluation takes 20 ms, as a kernel that loads at its first call."""

    calls: list[float] = []

    def at(self, t: float) -> RefSample:
        if not FirstSlowHold.calls:
            time.sleep(0.02)
        FirstSlowHold.calls.append(t)
        return super().at(t)


def test_the_set_up_of_a_realtime_loop_is_neither_in_sample_0s_lateness_nor_compute(monkeypatch):
    """What loads at its first call (a reference's kernel, ~3 ms in a fresh process) loads
    before the deadlines start: a fresh `heli run --realtime` missed its first 4-7 samples."""
    cfg = sim_config(**{"run.realtime": True, "safety.deadline_miss_budget": 1000000})
    monkeypatch.setattr(type(cfg.reference), "build", lambda self: FirstSlowHold(0.0, 0.0))
    FirstSlowHold.calls.clear()
    result = run_experiment(cfg)
    assert FirstSlowHold.calls[0] == 0.0  # it was evaluated, slowly, once before sample 0
    first = result.column("lateness_s")[0] + result.column("compute_s")[0]
    assert first < 0.01, first


class FailingPlant(SimPlant):
    """The simulator, losing its link after ``fail_after`` reads (a driver fault)."""

    def __init__(self, plant: SimPlant, fail_after: int) -> None:
        self.__dict__.update(plant.__dict__)
        self.fail_after = fail_after
        self.reads = 0
        self.safed = 0

    def read(self):
        self.reads += 1
        if self.reads > self.fail_after:
            raise DriverError("link lost")
        return super().read()

    def safe(self) -> None:
        self.safed += 1
        super().safe()


def test_a_driver_fault_is_logged_safed_and_closes_the_taps():
    cfg = sim_config()
    plant = FailingPlant(open_plant(cfg), fail_after=50)
    tap = RecordingTap()
    result = run_experiment(cfg, driver=plant, taps=[tap])
    assert (result.status, result.reason, len(result.samples)) == (Status.FAULT, "link lost", 50)
    assert plant.safed == 1
    (fault,) = [e for e in result.events if e.kind is EventKind.FAULT]
    assert fault.data == {"cause": "fault"} and fault.step == 50
    assert tap.closed is result


class BrokenPlant(FailingPlant):
    """The simulator, whose read raises a plain bug (not a DriverError) after ``fail_after``."""

    def read(self):
        self.reads += 1
        if self.reads > self.fail_after:
            raise ZeroDivisionError("float division by zero")
        return SimPlant.read(self)


def test_any_other_exception_ends_the_run_failed_at_zero_volts():
    cfg = sim_config()
    plant = BrokenPlant(open_plant(cfg), fail_after=30)
    tap = RecordingTap()
    result = run_experiment(cfg, driver=plant, taps=[tap])
    assert result.status is Status.FAILED
    assert result.reason == "ZeroDivisionError: float division by zero"
    assert len(result.samples) == 30 and plant.safed == 1 and plant.applied == (0.0, 0.0)
    (fault,) = [e for e in result.events if e.kind is EventKind.FAULT]
    assert fault.data["cause"] == "failed" and "in read" in fault.data["where"]
    assert result.events[-1].data["status"] == "failed"
    assert tap.closed is result


def test_a_command_waits_for_the_real_time_loop_to_be_between_samples():
    """Command work is slotted into the loop's sleep: at once when it fits before the next
    deadline, after the loop's next sample when it does not, never longer than the timeout."""
    control = RunControl()
    control.wait_between_samples(1e-3)  # not a real-time run: at once

    perf = time.perf_counter
    period = 0.010
    control.schedule = (perf() - 0.5 * period, period)  # sample 0 was due 5 ms ago ...
    control.samples_done = 1  # ... and is done: 5 ms to sample 1
    began = perf()
    control.wait_between_samples(1e-3)
    assert perf() - began < 0.004

    control.schedule = (perf() - 0.95 * period, period)  # sample 1 due in 0.5 ms: too close
    control.samples_done = 1
    done_at = []

    def take_sample_1():
        time.sleep(0.003)
        done_at.append(perf())
        control.samples_done = 2

    loop = threading.Thread(target=take_sample_1)
    loop.start()
    control.wait_between_samples(1e-3, timeout_s=1.0)
    returned = perf()
    loop.join()
    assert done_at and returned >= done_at[0], "it waited for sample 1 to be taken"
    assert returned - done_at[0] < 0.5, "and went on once it was"

    control.schedule = (perf() - 0.99 * period, period)  # a loop that never takes sample 1
    control.samples_done = 1
    began = perf()
    control.wait_between_samples(1e-3, timeout_s=0.05)
    assert 0.05 <= perf() - began < 0.5

    control.loop_over.set()  # the loop is over: nothing to wait for
    began = perf()
    control.wait_between_samples(1e-3, timeout_s=5.0)
    assert perf() - began < 0.5


def test_a_soft_start_ramps_the_limits_and_the_simulator_keeps_none():
    """safety.soft_start_s: the voltage limits ramp from 0 over that time from the first
    sample; unset in the simulator there is none, and the paper's run is the kernel's, bit
    for bit the same as with the soft start set to 0."""
    plain = run_experiment(sim_config())
    zero = run_experiment(sim_config(**{"safety.soft_start_s": 0.0}))
    signals = [COLUMN[n] for n in NAMES if n not in ("period_s", "compute_s", "lateness_s")]
    assert np.array_equal(plain.samples[:, signals], zero.samples[:, signals], equal_nan=True)
    assert not [e for e in plain.events if e.kind is EventKind.SOFT_START]
    soft = run_experiment(sim_config(**{"safety.soft_start_s": 0.25}))
    t, u = soft.column("time_s"), soft.column("u_pitch")
    ramp = t < 0.25
    limit = 24.0 * t[ramp] / 0.25
    assert u[0] == 0.0 and np.all(np.abs(u[ramp]) <= limit + 1e-9)
    assert np.isclose(np.abs(u[ramp][1:]), limit[1:]).sum() > 100  # the ramp held it back
    (event,) = [e for e in soft.events if e.kind is EventKind.SOFT_START]
    assert "ramp from 0 to pitch [-24, 24] V and yaw [-24, 24] V over 0.25 s" in event.message
