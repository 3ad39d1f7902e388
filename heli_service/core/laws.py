"""The laws a run can take, each one named value: its one line of doc, the signals only it
has (beyond what every law gives: v, U and e per axis), whether it has a funnel, and where its
parameters are in :class:`~heli_service.core.controller.ControllerParams`.

The recording, the dashboards and the metrics take a run's signals from here: a law without a
funnel has no funnel panel and no funnel metrics, not columns of NaN that look like data.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from heli_service.core.controller import Variant
from heli_service.core.kernels.layout import (
    O_INTEGRAL,
    O_SEED_END,
    O_SEED_FIRST,
    OUT_FIELDS,
    OWN_SIGNALS,
)

#: the seed family's own outputs: the funnel (bound, ω, clock, Ψ), the NN, Ξ̂, the decoupling
SEED_SIGNALS = OUT_FIELDS[O_SEED_FIRST:O_SEED_END]
#: the baselines' integrators of e
INTEGRAL_SIGNALS = OUT_FIELDS[O_INTEGRAL : O_INTEGRAL + 2]


@dataclass(frozen=True, slots=True)
class Law:
    """One law of the bench."""

    name: Variant | str  #: a built-in's Variant, or a plug-in's name (heli_service.plugin)
    doc: str  #: one line
    own_signals: tuple[str, ...]  #: the signals only this law has (names of schema.SIGNALS)
    funnel: bool  #: it has a funnel (bound, Ψ) to judge and to draw
    #: its parameters' field of ControllerParams ("": the seed's own fields; "law": a
    #: plug-in's, ``[controller.law]``)
    params: str
    doc_module: str  #: the module whose docstring is its whole doc (``heli laws NAME``)
    #: a plug-in's own signals, (name, unit) each, recorded in the :data:`OWN_SIGNALS`
    #: columns in this order (its ``own_signals`` are those columns)
    labels: tuple[tuple[str, str], ...] = ()


_SEED = (SEED_SIGNALS, True)
_BASELINE = (INTEGRAL_SIGNALS, False)
_SEED_DOC, _BASELINE_DOC = "heli_service.core.controller", "heli_service.core.baselines"

LAWS: dict[Variant, Law] = {
    Variant(law.name): law
    for law in (
        Law(Variant.PPC, "the seed's adaptive RBF-NN law with global PPC", *_SEED, "", _SEED_DOC),
        Law(Variant.NO_PPC, "the seed's law without PPC (its ablation)", *_SEED, "", _SEED_DOC),
        Law(
            Variant.CLASSIC_PPC,
            "the seed's law with conventional PPC (a finite funnel)",
            *_SEED,
            "classic",
            _SEED_DOC,
        ),
        Law(
            Variant.LQR_I,
            "LQR with integral action, Quanser's courseware design",
            *_BASELINE,
            "lqr_i",
            _BASELINE_DOC,
        ),
        Law(
            Variant.PID,
            "a PID per axis with gravity feed-forward",
            *_BASELINE,
            "pid",
            _BASELINE_DOC,
        ),
    )
}

#: every signal that only some law has (a plug-in's own: the generic OWN_SIGNALS columns)
LAW_ONLY_SIGNALS = frozenset(
    (*(name for law in LAWS.values() for name in law.own_signals), *OWN_SIGNALS)
)
#: how many own signals a plug-in law may record
MAX_OWN_SIGNALS = len(OWN_SIGNALS)


#: what a law's name may be (a plug-in's too): it is a config value, a file name and a label
LAW_NAME = re.compile(r"^[a-z][a-z0-9_]{0,39}$")

#: the plug-in laws this process has found (:mod:`heli_service.plugin` registers them)
_PLUGINS: dict[str, Law] = {}


def register(law: Law) -> None:
    """Know the plug-in law ``law`` by its name from now on."""
    _PLUGINS[str(law.name)] = law


def plugin_law(name: str, doc: str, module: str, labels: tuple[tuple[str, str], ...] = ()) -> Law:
    """A plug-in law's :class:`Law`: no funnel, its own signals ``labels`` (name, unit) in the
    first of the :data:`OWN_SIGNALS` columns."""
    return Law(name, doc, OWN_SIGNALS[: len(labels)], False, "law", module, tuple(labels))


def remember_recorded(variant: str, labels: tuple[tuple[str, str], ...]) -> None:
    """Know a plug-in law this process has not loaded (a recorder's process, a reader of its
    recording) by the own signals its recording names, unless it is known already."""
    if variant in _BUILTIN_NAMES or variant in _PLUGINS or not labels:
        return
    register(plugin_law(variant, "a law not installed here", "", labels))


def law_of(variant: str) -> Law:
    """The law named ``variant``: a built-in one, a plug-in this process has found, or (a
    recording of a law not installed here) one with no signals of its own and no funnel."""
    if variant in _BUILTIN_NAMES:
        return LAWS[Variant(variant)]
    known = _PLUGINS.get(variant)
    if known is not None:
        return known
    return Law(variant, "a law not installed here", (), False, "law", "")


_BUILTIN_NAMES = frozenset(str(v) for v in Variant)
