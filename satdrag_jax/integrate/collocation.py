"""Gauss-Legendre collocation solved by Picard iteration.

An alternative integrator of a drag arc (``solver.method = "collocation"``): the state at
``n`` Gauss nodes is iterated to the fixed point of the collocation equations, warm-started
from the previous revolution. It reports only whether an event crossed at its nodes
([`collocation_crossed`][satdrag_jax.integrate.collocation.collocation_crossed]); its caller locates the stop with RK4.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax


@functools.cache
def _gauss_collocation(n: int):
    """Nodes, weights and integration matrices of ``n``-point Gauss-Legendre collocation.

    On ``s in [-1, 1]``: nodes ``s_j`` and weights ``w_j``; ``S[j, k]`` integrates the
    ``k``-th Lagrange basis polynomial from ``-1`` to ``s_j`` (through the Legendre expansion
    of the interpolant, exact by discrete orthogonality on the nodes, and
    ``int_{-1}^s P_m = (P_{m+1} - P_{m-1}) / (2m + 1)``).
    """
    s, w = np.polynomial.legendre.leggauss(n)
    m = np.arange(n)
    vander = np.polynomial.legendre.legvander(s, n - 1)  # P_0..P_{n-1} at the nodes
    to_legendre = (vander * w[:, None]).T * ((2 * m + 1) / 2.0)[:, None]  # (coef, node)
    anti = np.polynomial.legendre.legint(to_legendre, lbnd=-1.0, axis=0)  # (n + 1, node)
    S = np.polynomial.legendre.legval(s, anti).T  # (node, node)
    return s, w, S


class Collocation(NamedTuple):
    """A collocation solve over ``[x0, x1]`` (see [`collocation_solve`][satdrag_jax.integrate.collocation.collocation_solve]).

    Attributes:
        x0, x1: the segment.
        y0: initial state.
        nodes: abscissae of the Gauss nodes, ``(n,)``.
        ys: states at the nodes, ``(d, n)`` (component-major: see [`collocation_solve`][satdrag_jax.integrate.collocation.collocation_solve]).
        y1: state at ``x1``.
        residual: estimated error left in the node states, relative to each component's
            increment over the segment: ``r^2 / r_prev`` from the changes ``r`` and
            ``r_prev`` of the last two sweeps (contraction ``r / r_prev`` times ``r``);
            ``inf`` where not finite or where one sweep from ``y0`` gives no estimate.
    """

    x0: jnp.ndarray
    x1: jnp.ndarray
    y0: jnp.ndarray
    nodes: jnp.ndarray
    ys: jnp.ndarray
    y1: jnp.ndarray
    residual: jnp.ndarray


def collocation_solve(f: Callable, x0, x1, y0, args, n: int, iterations, guess=None) -> Collocation:
    """Integrate ``dy/dx = f`` over ``[x0, x1]`` by ``n``-point Gauss collocation.

    The states at the Gauss nodes solve ``Y = y0 + (h/2) S F(Y)`` (the Gauss-Legendre implicit
    Runge-Kutta method with ``n`` stages over one step, order ``2n`` at ``x1``), by Picard
    iteration from ``Y = y0``: each of the ``iterations`` sweeps evaluates ``f`` at all nodes
    at once (one vectorised call) and gains a factor of about ``h ||df/dy||`` in accuracy. That
    suits a state that moves little over the segment while its rate is a sharp pulse, as the
    osculating elements do across a drag arc: few sweeps, and no sequential steps.

    Args:
        f: right-hand side ``f(x, y, args)`` on a 1-D state.
        x0, x1: segment ends (a zero-length segment returns ``y0``).
        y0: initial state.
        args: passed to ``f``.
        n: number of Gauss nodes (static).
        iterations: number of Picard sweeps, i.e. evaluations of ``f`` at the nodes (may be
            traced).
        guess: optional first iterate, as increments ``Y - y0`` at the nodes, ``(d, n)``
            (e.g. those of a similar segment: a revolution's drag arc is nearly the last
            one's, which saves a sweep); ``None`` starts from ``Y = y0``.
    """
    s, w, S = _gauss_collocation(n)
    x0, x1 = jnp.asarray(x0, float), jnp.asarray(x1, float)
    half = 0.5 * (x1 - x0)
    xs = x0 + half * (jnp.asarray(s) + 1.0)
    # Component-major node arrays, (d, n): each component's node values are contiguous, so
    # the right-hand side vectorises over the nodes (and over a batch). The node-major (n, d)
    # layout, strided by d, runs 5.7x slower for a batch of 1024 (2 sweeps, n = 16).
    fv = jax.vmap(f, in_axes=(0, 1, None), out_axes=1)
    ST = jnp.asarray(S.T)
    col = y0[:, None]

    def sweep(_, c):
        _, Y_eval, F = c
        Y = col + half * (F @ ST)
        return Y_eval, Y, fv(xs, Y, args)

    start = jnp.broadcast_to(col, y0.shape + (n,)) if guess is None else col + guess
    Y_before, Y_eval, F = lax.fori_loop(0, iterations - 1, sweep,
                                        (jnp.broadcast_to(col, start.shape), start, fv(xs, start, args)))
    ys = col + half * (F @ ST)
    y1 = y0 + half * (F @ jnp.asarray(w))
    # Error estimate from the last two sweeps' changes (relative to each component's
    # increment over the segment): contraction k = r / r_prev, error left ~ k r.
    scale = jnp.max(jnp.abs(ys - col), axis=1, keepdims=True)
    scale = jnp.where(scale > 0.0, scale, 1.0)
    r = jnp.max(jnp.abs(ys - Y_eval) / scale)
    r_prev = jnp.max(jnp.abs(Y_eval - Y_before) / scale)
    est = jnp.where(r > 0.0, r * r / jnp.where(r_prev > 0.0, r_prev, 0.0), 0.0)
    residual = lax.stop_gradient(jnp.where(jnp.isfinite(est), est, jnp.inf))
    return Collocation(x0, x1, y0, xs, ys, y1, residual)


def collocation_crossed(c: Collocation, event: Callable):
    """Whether ``event <= 0`` at the start, any node or the end of a collocation solve."""
    g = jax.vmap(event, in_axes=1)(jnp.concatenate([c.y0[:, None], c.ys, c.y1[:, None]], axis=1))
    return jnp.any(g <= 0.0)
