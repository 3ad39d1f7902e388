"""Laws from other packages: what a plug-in law is (:class:`PluginLaw`), and how a run finds
one, by the name an installed package gives it (entry-point group :data:`GROUP`) or, for a
local run, by ``module:attribute`` (``heli run --law``).

A plug-in law gives v per axis [V] from the measurement, the reference and the time; the loop
around it is the one every law runs in (the safety supervisor, the clamp to the plant's limits,
the recording, the telemetry, the metrics, the sweeps). Its step is a numba function (then the
loop around it is compiled with it and cached against its package's source:
:func:`heli_service.compiled.kernels`) or plain Python (then the loop runs as Python too, and
a sweep says what that costs).

Nothing here is imported on a remote client's word: the service resolves only names its own
config allows (``[service] laws``), from the packages installed on its own machine.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from heli_service.errors import ConfigError

#: the entry-point group an installed package names its laws in (``name = "module:attribute"``)
GROUP = "heli_service.laws"
_ORIGIN = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


@dataclass(frozen=True)
class PluginLaw:
    """A control law from another package.

    ``step(params, state, t, pitch, yaw, pitch_rate, yaw_rate, ref_pitch, ref_yaw,
    ref_pitch_rate, ref_yaw_rate, ref_pitch_acc, ref_yaw_acc) -> (v_pitch, v_yaw)``: the
    voltage demand per axis [V] at ``t`` [s since run start] for the measurement (rad, rad/s)
    and the reference sample (rad, rad/s, rad/s²). ``params`` is the float64 array
    :attr:`pack` made at the start, ``state`` the law's own float64 state (:attr:`state_size`
    floats, zeros at the start), which the step updates in place. The loop saturates v at the
    controller's ``u_max`` (U), then clamps to the plant's limits.
    """

    name: str  #: what a run calls it (``run.variant``, ``--variant``): lower case, not a built-in's
    doc: str  #: one line; the module's docstring is the whole doc (``heli laws NAME``)
    step: Callable[..., tuple[float, float]]  #: a numba ``@njit`` function, or plain Python
    #: a frozen dataclass of the law's parameters, every field with a default and a ``#:``
    #: comment with its unit (``[controller.law]`` in the config sets them); None: none
    params: type | None = None
    #: (params instance, the controller's nominal HeliParams, sample period [s]) → the float64
    #: array the step gets; None: the params' fields in order, a (pitch, yaw) pair as 2 floats
    pack: Callable[[Any, Any, float], np.ndarray] | None = None
    state_size: int = 0  #: floats of the law's own state
    #: its own signals, (name, unit) each: the first ``len(signals)`` floats of its state,
    #: which its step writes every sample; recorded (``/law/signals``), exported and in
    #: telemetry beside every law's signals. At most 4, names lower case.
    signals: tuple[tuple[str, str], ...] = ()
    #: (params instance, pitch, yaw, ref_pitch, ref_yaw [rad] at the first measurement) →
    #: None to start, or one line saying why the law cannot start from there (the run then
    #: ends ``infeasible`` before any voltage, as conventional PPC's does); None: it starts
    #: from anywhere
    start_check: Callable[[Any, float, float, float, float], str | None] | None = None
    origin: str = ""  #: ``module:attribute`` it was loaded from (set when it is found)

    @property
    def compiled(self) -> bool:
        """Its step is a numba function (the loop around it then compiles with it)."""
        return hasattr(self.step, "py_func")

    def parameters(self, values: dict[str, Any]) -> Any:
        """Its params instance from ``[controller.law]``'s ``values``; ConfigError naming the
        first bad key."""
        if self.params is None:
            if values:
                raise ConfigError(
                    f"law {self.name!r} takes no parameters; remove [controller.law]"
                    f" ({', '.join(values)})"
                )
            return None
        import pydantic

        known = {field.name for field in dataclasses.fields(self.params)}
        for key in values:
            if key not in known:
                raise ConfigError(
                    f"unknown key 'controller.law.{key}' for law {self.name!r};"
                    f" its keys: {', '.join(sorted(known))} (see `heli laws {self.name}`)"
                )
        try:
            adapter: pydantic.TypeAdapter[Any] = pydantic.TypeAdapter(self.params)
            return adapter.validate_python(values)
        except pydantic.ValidationError as err:
            first = err.errors()[0]
            key = ".".join(str(part) for part in first["loc"])
            raise ConfigError(
                f"controller.law.{key}: {first['msg']} (got {first.get('input')!r})"
            ) from None

    def refusal(
        self, params: Any, pitch: float, yaw: float, ref_pitch: float, ref_yaw: float
    ) -> str | None:
        """Why the law cannot start from this first measurement and reference [rad] (its
        :attr:`start_check`'s line), or None. A check that raises is a bug of the law: a
        RuntimeError naming it (the run fails, before any voltage)."""
        if self.start_check is None:
            return None
        try:
            said = self.start_check(params, pitch, yaw, ref_pitch, ref_yaw)
        except Exception as exc:
            raise RuntimeError(
                f"law {self.name!r}: its start_check raised {type(exc).__name__}: {exc}"
            ) from exc
        if said is None or said == "":
            return None
        return " ".join(str(said).split())  # one line, whatever it returned

    def law_floats(self, params: Any, model: Any, period_s: float) -> np.ndarray:
        """The float64 array its step gets as ``params``."""
        if self.pack is not None:
            return np.asarray(self.pack(params, model, period_s), dtype=np.float64).reshape(-1)
        if params is None:
            return np.zeros(0)
        floats: list[float] = []
        for field in dataclasses.fields(params):
            value = getattr(params, field.name)
            floats.extend(float(v) for v in (value if isinstance(value, tuple) else (value,)))
        return np.array(floats, dtype=np.float64)


#: the plug-in laws this process has found, by name
_FOUND: dict[str, PluginLaw] = {}


def builtin_names() -> tuple[str, ...]:
    """The built-in laws' names."""
    from heli_service.core.controller import Variant

    return tuple(str(v) for v in Variant)


def installed() -> dict[str, str]:
    """The laws installed packages name in :data:`GROUP`: name → ``module:attribute``
    (nothing is imported)."""
    return {ep.name: ep.value for ep in metadata.entry_points(group=GROUP)}


def load(origin: str, expected_name: str | None = None) -> PluginLaw:
    """The plug-in law at ``origin`` (``module:attribute``), checked and remembered by name;
    one-line ConfigError for what is wrong with it."""
    if not _ORIGIN.match(origin):
        raise ConfigError(f"--law {origin!r}: give it as module:attribute, e.g. my_laws:SMC")
    module_name, attribute = origin.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ConfigError(
            f"law {origin!r}: cannot import {module_name!r} ({err}); install its package"
            " or put it on PYTHONPATH"
        ) from None
    except Exception as err:  # its module's own code failed (a SyntaxError, a raise, …)
        where = f" (line {err.lineno})" if isinstance(err, SyntaxError) and err.lineno else ""
        raise ConfigError(
            f"law {origin!r}: importing {module_name!r} failed: {type(err).__name__}: "
            f"{getattr(err, 'msg', None) or err}{where}; fix the law's module"
        ) from None
    law = getattr(module, attribute, None)
    if not isinstance(law, PluginLaw):
        raise ConfigError(
            f"law {origin!r}: {attribute!r} is not a heli_service.plugin.PluginLaw"
            f" (got {type(law).__name__})"
        )
    _check(law, origin)
    if expected_name is not None and law.name != expected_name:
        raise ConfigError(
            f"law {origin!r} is named {law.name!r}, not {expected_name!r} (its entry point's"
            " name must be the law's)"
        )
    law = dataclasses.replace(law, origin=origin)
    known = _FOUND.get(law.name)
    if known is not None and known.origin != origin:
        raise ConfigError(f"two laws are named {law.name!r}: {known.origin} and {origin}")
    _FOUND[law.name] = law
    _register(law)
    return law


def _check(law: PluginLaw, origin: str) -> None:
    from heli_service.core.laws import LAW_NAME

    if not isinstance(law.name, str) or not LAW_NAME.match(law.name):
        raise ConfigError(f"law {origin!r}: name {law.name!r} must match {LAW_NAME.pattern}")
    if law.name in builtin_names():
        raise ConfigError(f"law {origin!r}: {law.name!r} is a built-in law's name; rename it")
    if not callable(law.step):
        raise ConfigError(f"law {origin!r}: step is not callable")
    if law.params is not None:
        if not dataclasses.is_dataclass(law.params):
            raise ConfigError(f"law {origin!r}: params must be a dataclass")
        missing = [
            f.name
            for f in dataclasses.fields(law.params)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        ]
        if missing:
            raise ConfigError(f"law {origin!r}: params fields without a default: {missing}")
    if law.start_check is not None and not callable(law.start_check):
        raise ConfigError(f"law {origin!r}: start_check must be callable or None")
    if not isinstance(law.state_size, int) or not 0 <= law.state_size <= 4096:
        raise ConfigError(f"law {origin!r}: state_size must be an int in [0, 4096]")
    _check_signals(law, origin)


def _check_signals(law: PluginLaw, origin: str) -> None:
    from heli_service.core.laws import LAW_NAME, MAX_OWN_SIGNALS
    from heli_service.schema import NAMES

    signals = law.signals
    shape = "a tuple of (name, unit) pairs, e.g. (('s_pitch', 'rad/s'),)"
    if not isinstance(signals, tuple) or not all(
        isinstance(pair, tuple) and len(pair) == 2 and all(isinstance(part, str) for part in pair)
        for pair in signals
    ):
        raise ConfigError(f"law {origin!r}: signals must be {shape}")
    names = [name for name, _ in signals]
    if len(names) > MAX_OWN_SIGNALS:
        raise ConfigError(
            f"law {origin!r}: {len(names)} signals; a law records at most {MAX_OWN_SIGNALS}"
        )
    if len(names) > law.state_size:
        raise ConfigError(
            f"law {origin!r}: {len(names)} signals but state_size {law.state_size}; its signals"
            " are its state's first floats (raise state_size)"
        )
    for name in names:
        if not LAW_NAME.match(name) or name in NAMES:
            raise ConfigError(
                f"law {origin!r}: signal name {name!r} must match {LAW_NAME.pattern} and not be"
                " one of every run's signals"
            )
    if len(set(names)) != len(names):
        raise ConfigError(f"law {origin!r}: a signal is named twice: {names}")


def _register(law: PluginLaw) -> None:
    from heli_service.core import laws

    module = law.origin.split(":")[0]
    laws.register(laws.plugin_law(law.name, law.doc, module, law.signals))


def find(name: str, origin: str | None = None) -> PluginLaw:
    """The plug-in law ``name``: one this process has found, else the one at ``origin``
    (a local run's ``--law``), else the installed package's that names it in :data:`GROUP`;
    one-line ConfigError when there is none."""
    if name in _FOUND:
        return _FOUND[name]
    if origin:  # a compare's or a sweep's other laws are not the one --law loaded
        law = load(origin)
        if law.name == name:
            return law
    entry = installed().get(name)
    if entry is None:
        known = ", ".join((*builtin_names(), *installed()))
        raise ConfigError(
            f"no law named {name!r}; the laws here are: {known} (a law of your own: install"
            f" its package, which names it in the entry-point group {GROUP}, or --law"
            " module:attribute)"
        )
    return load(entry, expected_name=name)


def every_installed() -> list[PluginLaw]:
    """Every installed plug-in law, loaded (``heli laws``: a local command)."""
    return [find(name) for name in sorted(installed())]


def source_digest(law: PluginLaw) -> str:
    """A digest of the source a compiled loop of ``law`` depends on: every module of its
    top-level package (or its module alone, outside a package), names and contents."""
    module_name = law.origin.split(":")[0]
    top = sys.modules[module_name.split(".")[0]]
    file = Path(getattr(top, "__file__", "") or "")
    files = sorted(file.parent.rglob("*.py")) if file.name == "__init__.py" else [file]
    digest = hashlib.sha256(law.origin.encode())
    for path in files:
        digest.update(str(path.relative_to(file.parent)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]
