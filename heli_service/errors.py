"""One exception type per kind of failure at the edge; the CLI turns each into one line."""


class HeliError(Exception):
    """Base of every error the CLI reports as a single line (never a traceback)."""


class ConfigError(HeliError):
    """A configuration file, override or option is malformed or out of range."""

    key: str | None = None  #: the config key it is about, when one (dotted)


class EndpointUnreachable(ConfigError):
    """Nothing listens at the Zenoh endpoint a client was told to connect to (yet)."""


class DriverError(HeliError):
    """A plant driver could not be opened, or failed while running."""


class RecordingError(HeliError):
    """A recording cannot be written or read back."""


class SafetyTrip(HeliError):
    """The safety supervisor stopped the run (envelope, NaN, deadline budget, abort)."""


class Infeasible(HeliError):
    """The control law cannot start from the plant's state (conventional PPC: |e(0)| ≥ ρ0).

    An outcome of a run, not bad input: the run ends before its first voltage, status
    ``infeasible``.
    """
