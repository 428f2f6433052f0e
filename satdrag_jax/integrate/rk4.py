"""Fixed-step RK4 on ``lax.scan``, with a stop event located inside its step.

Nothing here knows about satellites. A right-hand side is ``f(x, y, args) -> dy/dx`` on a 1-D
state array ``y``; an event is ``g(y) -> scalar``, positive while the integration may go on,
crossing to ``<= 0`` where it must stop. The stop is re-stepped from the start of the step in
which it happens ([`locate_event`][satdrag_jax.integrate.events.locate_event]), so the endpoint has the
scheme's own accuracy, and it is differentiated by the implicit-function theorem.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
from jax import lax

from .events import locate_event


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


_RK4_C = (0.0, 0.5, 0.5, 1.0)  # stage abscissae; each stage's increment is c_i h k_{i-1}
_RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)


def rk4_step(f: Callable, x, y, h, args):
    """One classical fourth-order Runge-Kutta step of size ``h`` from ``(x, y)``.

    The four stages are a ``fori_loop`` over one traced copy of ``f``: unrolled, each call
    site put another copy of the right-hand side (and of its derivative) into the compiled
    program.
    """
    y = jnp.asarray(y)
    dtype = jnp.result_type(y, h)
    c, b = jnp.asarray(_RK4_C, dtype), jnp.asarray(_RK4_B, dtype)

    def stage(i, carry):
        k, acc = carry
        k = f(x + c[i] * h, y + (c[i] * h) * k, args)
        return k, acc + b[i] * k

    zero = jnp.zeros(y.shape, dtype)
    _, acc = lax.fori_loop(0, 4, stage, (zero, zero))
    return y + h * acc


def rk4_segment(f: Callable, x0, x1, y0, n: int, args, event: Callable | None = None) -> Segment:
    """Integrate ``dy/dx = f`` from ``x0`` to ``x1`` in ``n`` equal RK4 steps.

    Args:
        f: right-hand side ``f(x, y, args)``.
        x0, x1: segment ends (``x1 >= x0``; a zero-length segment returns ``y0``).
        y0: initial state.
        n: number of steps (static).
        args: passed to ``f``.
        event: optional ``g(y)``; the first step after which ``g <= 0`` is where the segment
            stops, located inside that step by [`locate_event`][satdrag_jax.integrate.events.locate_event].

    Returns:
        A [`Segment`][satdrag_jax.integrate.rk4.Segment].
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
