"""The plant a run drives: the driver that ``[plant]`` of the config describes."""

from __future__ import annotations

from drivers.base import Driver
from drivers.sim import SimPlant
from heli_service.config import Config
from heli_service.errors import ConfigError


def open_plant(cfg: Config) -> Driver:
    """The driver for ``cfg.plant.kind``: the simulator, the serial DAQ or a Quanser card."""
    plant = cfg.plant
    period = 1.0 / cfg.run.rate_hz
    limits = plant.voltage_limits()
    if plant.kind == "sim":
        return SimPlant(
            plant.true_params(),
            cfg.run.x0,
            period,
            limits=limits,
            realism=plant.realism.build(plant.calibration),
            substeps=plant.substeps,
            seed=cfg.run.seed,
        )
    if plant.kind == "serial":
        from drivers.serial_daq import SerialDriver

        if not plant.serial.port:
            raise ConfigError("--plant serial needs a port: --port PATH (or plant.serial.port)")
        return SerialDriver(
            plant.serial.port,
            period,
            limits=limits,
            calibration=plant.calibration.build(),
            velocity_cutoff_hz=plant.calibration.velocity_cutoff_hz,
            watchdog_ms=plant.serial.watchdog_ms,
            stale_s=plant.serial.stale_ms * 1e-3,
            retry_s=plant.serial.retry_ms * 1e-3,
            baudrate=plant.serial.baudrate,
        )
    if plant.kind == "quanser":
        from drivers.quanser import QuanserHILDriver

        q = plant.quanser
        return QuanserHILDriver(
            card_type=q.card_type,
            card_id=q.card_id,
            encoder_channels=q.encoder_channels,
            analog_channels=q.analog_channels,
            period_s=period,
            limits=limits,
            calibration=plant.calibration.build(),
            velocity_cutoff_hz=plant.calibration.velocity_cutoff_hz,
            watchdog_timeout_s=q.watchdog_s,
            amplifier_gain=q.amplifier_gain,
            dac_range_v=q.dac_range_v,
        )
    raise ConfigError(f"unknown plant '{plant.kind}'; use one of: sim, serial, quanser")
