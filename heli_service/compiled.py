"""Making the kernels ready: compile once (or load numba's on-disk cache), once per process,
and say so on stderr when it really compiles. Outside the core: the core is maths, this is
when and how that maths becomes machine code.
"""

from __future__ import annotations

import importlib.util
import inspect
import math
import os
import sys
import time
from collections.abc import Callable
from types import ModuleType
from typing import Any

import numba
import numpy as np

from heli_service.core.kernels import jit, layout, loop, model

JIT_DISABLED = os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")


class _CompileNotice(numba.core.event.Listener):
    """Says "compiling the control law (once)" on stderr when numba really compiles (a miss
    of the on-disk cache: numba's ``numba:compile`` event fires only then, not on a load)."""

    def __init__(self) -> None:
        self.told = False

    def on_start(self, event) -> None:
        if not self.told:
            self.told = True
            print("compiling the control law (once)", file=sys.stderr, flush=True)

    def on_end(self, event) -> None:
        pass


_READY: dict[str, object] = {}
_NOTICE = _CompileNotice()  # one line per process, whichever kernel compiles first


def compiled(function, warm_up: Callable[[], tuple], entry_point: bool = False) -> Any:
    """The kernel ``function`` compiled (or loaded from the cache) by calling it once per
    process on ``warm_up()``'s arguments, under the compile notice.

    With ``entry_point`` the compiled function for exactly those argument types is returned
    instead of the dispatcher: it skips numba's type dispatch (~0.3-0.5 µs of an ~1.5 µs
    call), for a caller that always passes the same types (Controller: float64
    arrays it built, floats). Under NUMBA_DISABLE_JIT, the plain function.
    """
    name = f"{function.__module__}.{getattr(function, '__name__', str(function))}"
    if name not in _READY:
        started = time.perf_counter()
        args = warm_up()
        with numba.core.event.install_listener("numba:compile", _NOTICE):
            function(*args)
        if entry_point and not JIT_DISABLED and hasattr(function, "overloads"):
            signature = tuple(numba.typeof(arg) for arg in args)
            function = function.overloads[signature].entry_point
        _READY[name] = function
        _LOAD_S[name] = time.perf_counter() - started
    return _READY[name]


#: how long making each kernel ready took in this process [s] (a compile or a cache load)
_LOAD_S: dict[str, float] = {}


def _law(plugin: Any, period_s: float = 1e-3) -> np.ndarray:
    """A ``law`` array to compile against: the seed's defaults, or the plug-in's."""
    from heli_service.core.controller import ControllerParams, law_parameters

    if plugin is None:
        return law_parameters(ControllerParams(), period_s)
    params = ControllerParams(
        variant=plugin.name, plugin=plugin, plugin_params=plugin.parameters({})
    )
    return law_parameters(params, period_s)


def compiled_law_step(plugin: Any = None):
    """The ``law_sample`` of the law's loop (:func:`kernels`), ready to call once per sample."""

    def warm_up() -> tuple:
        law = _law(plugin)
        return (law, loop.initial_state(law), 0.0, 0.1, 0.1, *(0.0,) * 8)

    return compiled(kernels(plugin).law_sample, warm_up, entry_point=True)


def compiled_law_step_at(plugin: Any = None):
    """The ``law_step_at`` of the law's loop (:func:`kernels`), ready to call once per
    sample."""

    def warm_up() -> tuple:  # built only when the kernel is not ready yet (not per run)
        law = _law(plugin)
        hold = np.array((1.0, 0.0, 0.0))
        return (law, loop.initial_state(law), hold, 0.0, 0.1, 0.1, 0.0, 0.0)

    return compiled(kernels(plugin).law_step_at, warm_up, entry_point=True)


def _warm_rk4_step() -> tuple:
    from heli_service.core.model import HeliParams

    return (model.model_array(HeliParams()), 0.1, 0.1, 0.0, 0.0, 1.0, 1.0, 1e-3)


def compiled_rk4_step():
    """:func:`~heli_service.core.kernels.model.rk4_step`, ready for a simulated plant stepped
    from Python (made ready when the plant is made: not at its first step, inside a
    real-time run's deadlines)."""
    return compiled(model.rk4_step, _warm_rk4_step)


def _warm_closed_loop(law: np.ndarray, count: int = 2) -> tuple:
    from heli_service.core.model import SEED_U_MAX_V, HeliParams

    width = len(layout.ROW_FIELDS)
    return (
        law,
        loop.initial_state(law),
        model.model_array(HeliParams()),
        np.zeros(4),
        np.array((1.0, 0.0, 0.0)),
        1e-3,
        1,
        np.array((-SEED_U_MAX_V, SEED_U_MAX_V, -SEED_U_MAX_V, SEED_U_MAX_V)),
        np.array((1.0, 3.0)),
        0,
        count,
        np.zeros((count, width)),
        np.arange(width, dtype=np.int64),
        np.zeros((2 * count, layout.EVENT_WIDTH)),
    )


def compiled_closed_loop(plugin: Any = None):
    """The ``closed_loop`` of the law's loop (:func:`kernels`), ready to call."""
    return compiled(kernels(plugin).closed_loop, lambda: _warm_closed_loop(_law(plugin)))


def _warm_closed_loop_many(law: np.ndarray, count: int = 2) -> tuple:
    one = _warm_closed_loop(law, count)
    state, plant_model, plant, ref, period_s, substeps, limits, envelope = one[1:9]
    from heli_service.core.kernels.metrics import METRIC_SLOTS

    def row(array: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(array, dtype=np.float64).reshape(1, -1)

    return (
        row(law), row(state), row(plant_model), row(plant), row(ref),
        np.array([period_s]), np.array([substeps], dtype=np.int64), row(limits),
        row(envelope), np.array([count], dtype=np.int64), np.full((1, count), np.inf),
        np.zeros(1), np.full(1, 1e-3), np.ones(1, dtype=np.bool_), np.ones(1, dtype=np.bool_),
        1, np.zeros((1, 2, METRIC_SLOTS)), np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64),
    )  # fmt: skip


def compiled_closed_loop_many(plugin: Any = None):
    """The ``closed_loop_many`` of the law's loop (:func:`kernels`): a sweep's chunk of
    scenarios in one call, on numba's threads, ready to call."""
    return compiled(kernels(plugin).closed_loop_many, lambda: _warm_closed_loop_many(_law(plugin)))


def cost_per_sample_s(plugin: Any = None, samples: int = 2000) -> float:
    """Seconds per sample of the law's offline closed loop here and now (a hold at 0 from
    x0 = 0 on the nominal plant, ``samples`` of them, the best of three): what a sweep says
    of a plain-Python law, beside the seed's."""
    run = compiled_closed_loop(plugin)
    law = _law(plugin)
    best = math.inf
    for _ in range(3):
        args = _warm_closed_loop(law, samples)
        started = time.perf_counter()
        run(*args)
        best = min(best, time.perf_counter() - started)
    return best / samples


# -- a plug-in law's own loop ------------------------------------------------------------------

#: the line of :mod:`~heli_service.core.kernels.loop` a plug-in's loop replaces
_LAW_LINE = "law_step = builtin.law_step\n"

#: what replaces it: the plug-in's step as a module global, wrapped to write the outputs
_PLUGIN_STEP = """\
from {module} import {attribute} as _PLUGIN
from heli_service.core.kernels.plugin import L_OWN as _L_OWN
from heli_service.core.kernels.plugin import outputs as _outputs

_own_step = _PLUGIN.step
{plain}

@jit
def law_step(
    law, state, t, pitch, yaw, pitch_rate, yaw_rate,
    ref_pitch, ref_yaw, ref_pitch_rate, ref_yaw_rate, ref_pitch_acc, ref_yaw_acc,
):
    v_p, v_y = _own_step(
        law[_L_OWN:], state[OUT_WIDTH:], t, pitch, yaw, pitch_rate, yaw_rate,
        ref_pitch, ref_yaw, ref_pitch_rate, ref_yaw_rate, ref_pitch_acc, ref_yaw_acc,
    )
    _outputs(law, state, v_p, v_y, pitch - ref_pitch, yaw - ref_yaw)
"""

#: a plain-Python law's loop runs as Python (numba cannot call it)
_PLAIN = "\n\ndef jit(function):\n    return function\n\n\njit_parallel = jit\n"

_LOOPS: dict[str, ModuleType] = {}


def kernels(plugin: Any = None) -> ModuleType:
    """The module of the loop that steps the law: :mod:`~heli_service.core.kernels.loop` for
    the built-in laws; for a plug-in (heli_service.plugin.PluginLaw), that module's source
    with its law line naming the plug-in's step, written once under the kernels' cache folder
    in a file named by a digest of the plug-in's package source. numba caches the loop's
    compiled code against that file, so an edit of the plug-in is a new file, compiled afresh:
    nothing compiled from a law's older source is ever loaded (numba's own cache would notice
    an edit only in the loop's file)."""
    if plugin is None:
        return loop
    if plugin.origin in _LOOPS:  # this process imported it already: no reading its sources
        return _LOOPS[plugin.origin]  # again (a controller's first step in real time asks)
    from heli_service.plugin import source_digest

    key = f"{plugin.name}_{source_digest(plugin)}"
    template = inspect.getsource(loop)
    if template.count(_LAW_LINE) != 1:
        raise RuntimeError(f"{loop.__file__}: its law line {_LAW_LINE!r} is not there once")
    module_name, attribute = plugin.origin.split(":")
    step = _PLUGIN_STEP.format(
        module=module_name, attribute=attribute, plain="" if plugin.compiled else _PLAIN
    )
    header = f"# generated by heli_service.compiled.kernels for the law {plugin.origin}\n"
    source = header + template.replace(_LAW_LINE, step)
    folder = jit.cache_dir() / "laws"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{key}.py"
    if not path.exists() or path.read_text() != source:
        partial = path.with_suffix(f".{os.getpid()}.tmp")
        partial.write_text(source)
        partial.replace(path)  # whole or not at all: another process may be importing it
    name = f"heli_service_law_{key}"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _LOOPS[plugin.origin] = module
    return module


def warm_all() -> float:
    """Compile (or load from the cache) now every kernel a command steps: what
    ``scripts/setup`` does after installing, so that the first ``heli run``, ``heli serve``
    or ``heli sweep`` of a fresh clone loads them (~0.4 s) instead of compiling (~6 s).
    Returns the seconds it took."""
    started = time.perf_counter()
    for ready in (
        compiled_closed_loop,
        compiled_law_step_at,
        compiled_law_step,
        compiled_rk4_step,
        compiled_closed_loop_many,
    ):
        ready()
    return time.perf_counter() - started
