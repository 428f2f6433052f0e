"""The exact model's adaptive solver: diffrax's Dopri8 with a bracketed event root finder.

A drag arc integrated with ``solver.method = "adaptive"`` runs on
``diffrax.diffeqsolve`` under a PID step-size controller; a stop inside the arc is a
diffrax event whose root is found by the same bracket as the fixed-step solver
([`satdrag_jax.integrate.events`][satdrag_jax.integrate.events]), kept inside the step that crossed it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import ClassVar

import jax.numpy as jnp

from .events import bracket, bracket_best, bracket_point, bracket_update
from .rk4 import Segment


@functools.cache
def _bracketed_root_finder_class():
    """The optimistix root finder of ``_bracketed_root_finder`` (built on first use:
    optimistix is imported only with diffrax)."""
    import optimistix as optx

    class BracketedRoot(optx.AbstractRootFinder):
        """Root of a scalar function in ``[lower, upper]`` (``options``), where it changes sign
        from positive to non-positive: [`bracket_point`][satdrag_jax.integrate.events.bracket_point] iterations until the bracket is
        narrower than ``atol + rtol |y|`` (or ``g`` is zero at an end)."""

        rtol: float
        atol: float
        norm: ClassVar[Callable] = jnp.abs

        def init(self, fn, y, args, options, f_struct, aux_struct, tags):
            lower = jnp.asarray(options["lower"], f_struct.dtype)
            upper = jnp.asarray(options["upper"], f_struct.dtype)
            return bracket(lower, fn(lower, args)[0], upper, fn(upper, args)[0])

        def step(self, fn, y, args, options, state, tags):
            s = bracket_point(state)
            gm, aux = fn(s, args)
            state = bracket_update(state, s, gm)
            return bracket_best(state), state, aux

        def terminate(self, fn, y, args, options, state, tags):
            narrow = jnp.abs(state.b - state.a) <= self.atol + self.rtol * jnp.abs(y)
            # A zero at the end y stands on (diffrax starts y at the step's end, where the
            # members of a batch without an event have their root: it stops them at once).
            best = bracket_best(state)
            zero = (jnp.minimum(jnp.abs(state.ta), jnp.abs(state.tb)) == 0.0) & (y == best)
            return narrow | zero, optx.RESULTS.successful

        def postprocess(self, fn, y, aux, args, options, state, tags, result):
            return y, aux, {}

    return BracketedRoot


def _bracketed_root_finder(rtol: float, atol: float):
    """A bracketed root finder for diffrax's events: the safeguarded Illinois iteration of
    [`locate_event`][satdrag_jax.integrate.events.locate_event] on ``[lower, upper]``, the step in which the event changed sign, to a
    bracket narrower than ``atol + rtol |t|`` (``t`` in the units of the independent
    variable). Unlike Newton's method it stays in the step, and on a minimum of stop
    functions it finds the crossing of the minimum (the stop reached first), whichever branch
    each iterate falls on."""
    return _bracketed_root_finder_class()(rtol=rtol, atol=atol)


def adaptive_segment(
    f: Callable, x0, x1, y0, args, event: Callable | None = None, rtol=1e-11, atol=1e-13,
    max_steps: int = 4096,
) -> Segment:
    """Integrate ``dy/dx = f`` from ``x0`` to ``x1`` with diffrax's adaptive Dopri8 solver.

    The event, if given, is located on the solver's dense output (order 7) inside the step
    where it crossed, by a bracketed root finder (``_bracketed_root_finder``), so the
    endpoint has the accuracy of the tolerances; its derivative is the implicit-function one
    (optimistix's implicit adjoint).
    """
    import diffrax

    length = x1 - x0
    nonempty = length > 0.0
    end = jnp.where(nonempty, x1, x0 + 1.0)  # a dummy span for an empty segment
    # On the dummy span the rate is zero: the steps grow at once to its end, whatever y0 is.
    term = diffrax.ODETerm(lambda x, y, a: jnp.where(nonempty, f(x, y, a), 0.0))
    kwargs = {}
    if event is not None:
        # The event is the minimum of several stop functions, kinked where two cross. Newton's
        # method on it follows the slope of whichever branch is the smaller at its iterate:
        # started where another branch than the crossing one was (the re-entry function,
        # flat along a drag arc), it left the root and came back a wrong point (a time stop
        # 0.15 h late). A bracket of the crossing in the step holds the root of the minimum,
        # i.e. of the stop that crossed first, whatever the branches. The bracket's width
        # bounds the error: it is closed to a few ulps of L.
        kwargs["event"] = diffrax.Event(lambda t, y, args, **kw: event(y),
                                        root_finder=_bracketed_root_finder(rtol=1e-15, atol=1e-18))
    sol = diffrax.diffeqsolve(
        term, diffrax.Dopri8(), x0, end, (end - x0) / 16.0, y0, args=args,
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps, saveat=diffrax.SaveAt(t1=True), throw=False,
        # Forward-mode differentiable: satdrag_jax.as_function computes every derivative,
        # reverse mode included, from forward-mode Jacobians (the default adjoint, reverse
        # mode's checkpointing, is a custom_vjp that jvp cannot pass).
        adjoint=diffrax.ForwardMode(), **kwargs,
    )
    x_end = jnp.where(nonempty, sol.ts[-1], x0)
    y_end = jnp.where(nonempty, sol.ys[-1], y0)
    hit = jnp.array(False)
    if event is not None and sol.event_mask is not None:
        hit = jnp.asarray(sol.event_mask).reshape(()) & nonempty
    return Segment(x_end, y_end, hit)
