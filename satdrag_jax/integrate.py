"""Integrators: fixed-step RK4 on ``lax.scan``, an adaptive solver, and exact stop events.

Nothing here knows about satellites. A right-hand side is ``f(x, y, args) -> dy/dx`` on a 1-D
state array ``y``; an event is ``g(y) -> scalar``, positive while the integration may go on,
crossing to ``<= 0`` where it must stop. The stop is located inside the step where it happens
(the state there is re-stepped from the step start, so the endpoint has the integrator's own
accuracy), and the endpoint is differentiated by the implicit-function theorem.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

_REFINE_ITERATIONS = 12


class Segment(NamedTuple):
    """Outcome of integrating over one segment.

    Attributes:
        x: where the segment ended (its end, or the event).
        y: state there.
        hit: whether the event stopped it.
    """

    x: jnp.ndarray
    y: jnp.ndarray
    hit: jnp.ndarray


def rk4_step(f: Callable, x, y, h, args):
    """One classical fourth-order Runge-Kutta step of size ``h`` from ``(x, y)``."""
    k1 = f(x, y, args)
    k2 = f(x + 0.5 * h, y + (0.5 * h) * k1, args)
    k3 = f(x + 0.5 * h, y + (0.5 * h) * k2, args)
    k4 = f(x + h, y + h * k3, args)
    return y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def locate_event(step: Callable, g: Callable, y0, h):
    """The fraction of a step at which ``g`` crosses zero, and the state there.

    ``step(y0, s)`` advances ``y0`` by ``s`` (``0 <= s <= h``); ``g(step(y0, 0)) > 0 >=
    g(step(y0, h))``. The root is bracketed and refined by the Illinois variant of regula falsi,
    then polished by one Newton step written so that its derivative with respect to anything
    ``y0`` or ``step`` depends on is the implicit-function derivative ``-g_param / g_s``.

    Returns:
        ``(s, y)``: the step length to the event and the state at the event.
    """

    def gs(s):
        return g(step(y0, s))

    g0 = gs(jnp.zeros_like(h))
    g1 = gs(h)

    def body(_, c):
        a, ga, b, gb, side = c
        denom = ga - gb
        s = jnp.where(denom != 0.0, (a * (-gb) + b * ga) / jnp.where(denom != 0.0, denom, 1.0), 0.5 * (a + b))
        s = jnp.clip(s, jnp.minimum(a, b), jnp.maximum(a, b))
        gm = gs(s)
        left = gm > 0.0  # root lies in [s, b]
        # Illinois: halve the function value kept at the end that stays twice in a row.
        new_a = jnp.where(left, s, a)
        new_ga = jnp.where(left, gm, jnp.where(side == -1, 0.5 * ga, ga))
        new_b = jnp.where(left, b, s)
        new_gb = jnp.where(left, jnp.where(side == 1, 0.5 * gb, gb), gm)
        new_side = jnp.where(left, 1, -1)
        return new_a, new_ga, new_b, new_gb, new_side

    a, ga, b, gb, _ = lax.fori_loop(
        0, _REFINE_ITERATIONS, body, (jnp.zeros_like(h), g0, h, g1, jnp.array(0))
    )
    a, ga, b, gb = (lax.stop_gradient(v) for v in (a, ga, b, gb))
    s_c = jnp.where(jnp.abs(ga) < jnp.abs(gb), a, b)
    # The value keeps its dependence on parameters; the slope in s is held fixed, so the
    # derivative of s is -g_param / g_s (implicit-function theorem) and s itself moves by a
    # last Newton correction.
    value, slope = jax.jvp(gs, (s_c,), (jnp.ones_like(s_c),))
    slope = lax.stop_gradient(slope)
    ok = slope != 0.0
    s = s_c - jnp.where(ok, value / jnp.where(ok, slope, 1.0), 0.0)
    return s, step(y0, s)


def rk4_segment(f: Callable, x0, x1, y0, n: int, args, event: Callable | None = None) -> Segment:
    """Integrate ``dy/dx = f`` from ``x0`` to ``x1`` in ``n`` equal RK4 steps.

    Args:
        f: right-hand side ``f(x, y, args)``.
        x0, x1: segment ends (``x1 >= x0``; a zero-length segment returns ``y0``).
        y0: initial state.
        n: number of steps (static).
        args: passed to ``f``.
        event: optional ``g(y)``; the first step after which ``g <= 0`` is where the segment
            stops, located inside that step by :func:`locate_event`.

    Returns:
        A :class:`Segment`.
    """
    h = (x1 - x0) / n

    if event is None:

        def body(y, i):
            return rk4_step(f, x0 + i * h, y, h, args), None

        y1, _ = lax.scan(body, y0, jnp.arange(n))
        return Segment(x1, y1, jnp.array(False))

    def body(carry, i):
        y, hit, i_hit, y_hit = carry
        x = x0 + i * h
        y_new = rk4_step(f, x, y, h, args)
        crossed = jnp.logical_and(~hit, event(y_new) <= 0.0)
        i_hit = jnp.where(crossed, i, i_hit)
        y_hit = jnp.where(crossed, y, y_hit)
        hit = hit | crossed
        return (jnp.where(hit, y, y_new), hit, i_hit, y_hit), None

    init = (y0, event(y0) <= 0.0, jnp.array(0), y0)
    (y1, hit, i_hit, y_before), _ = lax.scan(body, init, jnp.arange(n))
    x_before = x0 + i_hit * h

    def refine(_):
        s, y = locate_event(lambda yy, s: rk4_step(f, x_before, yy, s, args), event, y_before, h)
        return x_before + s, y

    def keep(_):
        return x1, y1

    # A state that already satisfies the event at the start stops there.
    started_hit = event(y0) <= 0.0
    x_end, y_end = lax.cond(hit & ~started_hit, refine, keep, None)
    x_end = jnp.where(started_hit, x0, x_end)
    y_end = jnp.where(started_hit, y0, y_end)
    return Segment(x_end, y_end, hit)


def adaptive_segment(
    f: Callable, x0, x1, y0, args, event: Callable | None = None, rtol=1e-11, atol=1e-13,
    max_steps: int = 4096,
) -> Segment:
    """Integrate ``dy/dx = f`` from ``x0`` to ``x1`` with diffrax's adaptive Dopri8 solver.

    The event, if given, is located by diffrax's Newton root finder on the solver's dense
    output (order 7), so the endpoint has the accuracy of the tolerances.
    """
    import diffrax
    import optimistix as optx

    term = diffrax.ODETerm(lambda x, y, a: f(x, y, a))
    length = x1 - x0
    nonempty = length > 0.0
    end = jnp.where(nonempty, x1, x0 + 1.0)  # a dummy span for an empty segment
    kwargs = {}
    if event is not None:
        kwargs["event"] = diffrax.Event(
            lambda t, y, args, **kw: event(y), root_finder=optx.Newton(rtol=1e-13, atol=1e-15)
        )
    sol = diffrax.diffeqsolve(
        term, diffrax.Dopri8(), x0, end, (end - x0) / 16.0, y0, args=args,
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps, saveat=diffrax.SaveAt(t1=True), throw=False, **kwargs,
    )
    x_end = jnp.where(nonempty, sol.ts[-1], x0)
    y_end = jnp.where(nonempty, sol.ys[-1], y0)
    hit = jnp.array(False)
    if event is not None and sol.event_mask is not None:
        hit = jnp.asarray(sol.event_mask).reshape(()) & nonempty
    return Segment(x_end, y_end, hit)
