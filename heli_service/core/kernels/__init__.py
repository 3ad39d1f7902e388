"""The compiled maths (issue 12, split by issue 26): the plant's step, the references and
each control law, scalar code over explicit float64 arrays compiled by numba in nopython mode
with ``cache=True``; with ``NUMBA_DISABLE_JIT=1`` the same source runs as plain Python.

No I/O and no Python objects inside: frozen parameters in, new state and outputs out. The
arrays' layouts are stated once, in :mod:`.layout` (which loads no numba); each law's maths is
its own module (:mod:`.seed`, :mod:`.lqr_i`, :mod:`.pid`); :mod:`.builtin` dispatches a sample to
the built-in law a ``law`` array names, :mod:`.plugin` writes the outputs around a plug-in's
v, and :mod:`.loop` steps its one law (``law_step``) per sample and over whole blocks of a
closed loop (a plug-in's loop is its source with that line naming the plug-in's step). Compiling, loading from
the cache and saying so is :mod:`heli_service.compiled`'s, outside the core.

Importing any module here but :mod:`.layout` imports numba (~0.3 s): callers import them
when they run the law.
"""
