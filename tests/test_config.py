"""The run configuration: defaults taken from the core, validation, overrides, TOML files."""

from __future__ import annotations

import math

import pytest

from heli_service import config
from heli_service.run.plant import open_plant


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
