"""Locating a stop event inside one step, by a bracketed root finder.

The event ``g`` changes sign between the start of a step and its end; the root is bracketed
and refined by regula falsi (Illinois-modified) with a bisection fallback when it stalls, each
trial point re-stepped from the start of the step with the integrator's own step. The same
bracket serves the fixed-step RK4 ([`locate_event`][satdrag_jax.integrate.events.locate_event]) and the adaptive exact solver's root
finder ([`satdrag_jax.integrate.diffrax_adapter`][satdrag_jax.integrate.diffrax_adapter]).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

# Regula-falsi iterations locating the event in an RK4 step. A root next to a flat end (a
# re-entry from 1e-9 km above the surface, at perigee) needs a few stalled iterations first
# (bracket_point): 12 left its time 2e-3 off, 16 converge it.
REFINE_ITERATIONS = 16


class Bracket(NamedTuple):
    """A bracket ``[a, b]`` of a root of ``g`` (``g(a) > 0 >= g(b)``, either end the lower).

    Attributes:
        a, b: the ends.
        ga, gb: the values regula falsi interpolates, ``g`` there as modified by the Illinois
            rule (halved at an end kept twice in a row).
        ta, tb: the true values ``g(a)``, ``g(b)``.
        side: which end the last point replaced (1: ``a``, -1: ``b``, 0: none yet).
        stalled: whether the last point, on the side of the end it replaced, left ``|g|``
            above half its value there (regula falsi made little progress).
        width0: the width of the initial bracket.
    """

    a: jnp.ndarray
    ga: jnp.ndarray
    b: jnp.ndarray
    gb: jnp.ndarray
    ta: jnp.ndarray
    tb: jnp.ndarray
    side: jnp.ndarray
    stalled: jnp.ndarray
    width0: jnp.ndarray


_TRUNCATION = 0.1
"""Truncation of a stalled regula-falsi point towards the midpoint, ``kappa w^2 / w0`` for a
bracket of width ``w`` (initially ``w0``): the ITP method's (Oliveira & Takahashi 2020).
"""


def bracket(a, ga, b, gb) -> Bracket:
    """The bracket ``[a, b]`` with the true values ``ga = g(a) > 0 >= gb = g(b)``."""
    width = jnp.abs(b - a)
    return Bracket(a, ga, b, gb, ga, gb, jnp.array(0), jnp.array(False),
                    jnp.where(width > 0.0, width, 1.0))


def bracket_point(c: Bracket):
    """The next point to try in a bracket: Illinois regula falsi, moved towards the midpoint
    after a stall.

    A root next to an end where ``g`` is nearly flat (the perigee radius falling from its
    stationary value at perigee, as ``g0 - c s^3``) puts every regula-falsi point next to
    that end, and the Illinois halving gains only a factor 2 per iteration on the ratio
    ``|g1 / g0|``: from 1e-9 km above the surface at perigee (ratio 1e7), 12 iterations left
    the bracket at [1.7e-4, 1] step lengths about a root at 4.4e-3, and the Newton step of
    [`locate_event`][satdrag_jax.integrate.events.locate_event], from the flat end, landed at 0.98, 11 m below the surface. After
    a stall the point is moved by ``kappa w^2 / w0`` towards the midpoint (at most to it),
    which reaches the root's scale in a few iterations; where regula falsi converges (no
    stall), it is untouched.
    """
    lo, hi = jnp.minimum(c.a, c.b), jnp.maximum(c.a, c.b)
    denom = c.ga - c.gb
    s = jnp.where(denom != 0.0, (c.a * (-c.gb) + c.b * c.ga) / jnp.where(denom != 0.0, denom, 1.0),
                  0.5 * (c.a + c.b))
    mid, width = 0.5 * (lo + hi), hi - lo
    shift = jnp.where(c.stalled, _TRUNCATION * width * width / c.width0, 0.0)
    s = s + jnp.sign(mid - s) * jnp.minimum(shift, jnp.abs(mid - s))
    return jnp.clip(s, lo, hi)


def bracket_update(c: Bracket, s, gm) -> Bracket:
    """The bracket after trying the point ``s``, where ``g = gm``."""
    left = gm > 0.0  # the root lies between s and b
    # Illinois: halve the value kept at the end that stays twice in a row.
    return Bracket(
        a=jnp.where(left, s, c.a),
        ga=jnp.where(left, gm, jnp.where(c.side == -1, 0.5 * c.ga, c.ga)),
        b=jnp.where(left, c.b, s),
        gb=jnp.where(left, jnp.where(c.side == 1, 0.5 * c.gb, c.gb), gm),
        ta=jnp.where(left, gm, c.ta), tb=jnp.where(left, c.tb, gm),
        side=jnp.where(left, 1, -1),
        stalled=jnp.abs(gm) > 0.5 * jnp.abs(jnp.where(left, c.ta, c.tb)),
        width0=c.width0,
    )


def bracket_best(c: Bracket):
    """The end of the bracket where ``|g|`` is the smaller, by the true values (the Illinois
    ones of an end kept several times are halved, and no longer say how near it is)."""
    return jnp.where(jnp.abs(c.ta) < jnp.abs(c.tb), c.a, c.b)


def locate_event(step: Callable, g: Callable, y0, h, iterations: int = REFINE_ITERATIONS):
    """The fraction of a step at which ``g`` crosses zero, and the state there.

    ``step(y0, s)`` advances ``y0`` by ``s`` (``0 <= s <= h``); ``g(step(y0, 0)) > 0 >=
    g(step(y0, h))``. The root is bracketed and refined by the Illinois variant of regula falsi
    (safeguarded against stalls, [`bracket_point`][satdrag_jax.integrate.events.bracket_point]), then polished by one Newton step
    written so that its derivative with respect to anything ``y0`` or ``step`` depends on is
    the implicit-function derivative ``-g_param / g_s``.

    Returns:
        ``(s, y)``: the step length to the event and the state at the event.
    """

    def gs(s):
        return g(step(y0, s))

    g0 = g(y0)  # step(y0, 0) is y0: no evaluation of the step
    g1 = gs(h)

    def body(_, c):
        s = bracket_point(c)
        return bracket_update(c, s, gs(s))

    c = lax.fori_loop(0, iterations, body, bracket(jnp.zeros_like(h), g0, h, g1))
    c = jax.tree_util.tree_map(lax.stop_gradient, c)
    a, b = c.a, c.b
    s_c = bracket_best(c)
    # The value keeps its dependence on parameters; the slope in s is held fixed, so the
    # derivative of s is -g_param / g_s (implicit-function theorem) and s itself moves by a
    # last Newton correction.
    value, slope = jax.jvp(gs, (s_c,), (jnp.ones_like(s_c),))
    slope = lax.stop_gradient(slope)
    ok = slope != 0.0
    correction = jnp.where(ok, value / jnp.where(ok, slope, 1.0), 0.0)
    # Keep the Newton step only where it stays in the bracket (a kinked or flat g can send it
    # anywhere); outside it the bracketed estimate stands.
    inside = lax.stop_gradient((s_c - correction >= jnp.minimum(a, b)) & (s_c - correction <= jnp.maximum(a, b)))
    s = s_c - jnp.where(inside, correction, 0.0)
    return s, step(y0, s)
