"""The per-sample signal table: one fact, used by the loop, the recording and the readers.

Each control sample is one row of floats in this column order. Units: s, rad, rad/s, V.
"""

from __future__ import annotations

SIGNALS: tuple[tuple[str, str], ...] = (
    ("step", "sample index"),
    ("time_s", "s, the driver's clock since run start"),
    ("pitch", "rad"),
    ("yaw", "rad"),
    ("pitch_rate", "rad/s"),
    ("yaw_rate", "rad/s"),
    ("pitch_ref", "rad"),
    ("yaw_ref", "rad"),
    ("e_pitch", "rad"),
    ("e_yaw", "rad"),
    ("bound_pitch", "rad, funnel half-width I(ω); inf at a funnel start"),
    ("bound_yaw", "rad"),
    ("v_p", "V, before saturation"),
    ("v_y", "V"),
    ("u_p", "V, applied"),
    ("u_y", "V"),
    ("weight_norm", "Frobenius norm of the NN weights"),
    ("xi_hat_p", "adaptive bound estimate"),
    ("xi_hat_y", ""),
    ("psi_p", "Ψ, |Ψ| < 1 inside the funnel"),
    ("psi_y", ""),
    ("period_s", "s, wall time since the previous sample"),
    ("compute_s", "s, read to write"),
    ("lateness_s", "s, start of the sample after its deadline (real time only)"),
)

NAMES: tuple[str, ...] = tuple(name for name, _ in SIGNALS)
COLUMN: dict[str, int] = {name: i for i, name in enumerate(NAMES)}
WIDTH = len(NAMES)
