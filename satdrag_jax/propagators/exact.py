"""The exact propagator: the equations (1.5)-(1.8), (3.1) marched revolution by revolution.

Each pass of the loop covers one revolution, centred on a perigee:

1. the drag-free part (density below ``exp(-cutoff)`` of the perigee density: under float64
   round-off of the pulse it would add to) is passed in closed form, elements fixed and time
   from Kepler's equation (1.10);
2. the drag arc ``theta in [-theta_c, 0]`` then ``[0, theta_c]`` is integrated in the
   longitude ``L`` with fixed-step RK4 or the adaptive solver. Perigee (and, on a full
   revolution, apogee) are segment ends, so the switched lift controls (2.1), (2.9) never
   change sign inside a step; the segment ends are moved onto the osculating perigee by
   Newton steps, since ``sigma`` (hence ``L`` at perigee) drifts while the arc is integrated.

Stops (``e``, perigee altitude, time, re-entry below the Earth's surface) are events located
inside the step where they occur; the time stop may also fall inside a coast, where it is
solved from Kepler's equation.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from ..dynamics import exact, kepler
from ..dynamics.averaged import arc_half_width
from ..dynamics.exact import DELTA, INC, NODE, TAU, Forces, K, P, Q
from ..dynamics.lift import lift_coefficient
from ..integrate.collocation import collocation_crossed, collocation_solve
from ..integrate.diffrax_adapter import adaptive_segment
from ..integrate.rk4 import Segment, rk4_segment, rk4_step
from ..params import Config, Params
from ..status import INVALID, PENDING, REENTERED, RUNNING, STEP_LIMIT, STOPPED

TWO_PI = 2.0 * jnp.pi


_ALIGN_ITERATIONS = 2
# A collocation pass whose estimated error left (Collocation.residual, relative to the
# increments over the arc) exceeds this has not converged: the drag is too strong for the
# Picard iteration (deep in the atmosphere, the last passes before re-entry), and that pass and
# every later one are integrated by RK4 instead. On paper-1 a warm pass estimates ~1e-10, the
# cold first pass ~1e-7.
_COLLOCATION_RESIDUAL = 1e-6


class Final(NamedTuple):
    """Final state of one exact trajectory, nondimensional."""

    y: jnp.ndarray  # state vector at the end
    L: jnp.ndarray  # longitude at the end
    sigma: jnp.ndarray  # continuous line of apsides at the end, rad
    status: jnp.ndarray
    iterations: jnp.ndarray
    history: jnp.ndarray | None  # (n, 8): tau, p, e, sigma, i, node, omega, rp per revolution


class _Carry(NamedTuple):
    L: jnp.ndarray
    y: jnp.ndarray
    m: jnp.ndarray  # index of the perigee the current arc is centred on
    sigma: jnp.ndarray  # continuous sigma at the last pass
    status: jnp.ndarray
    n: jnp.ndarray
    history: jnp.ndarray | None
    # Collocation only: node increments of the last pass's two half arcs, (2, state, nodes),
    # the first iterate of the next pass; and whether that pass was a whole drag arc.
    guess: jnp.ndarray | None = None
    warm: jnp.ndarray | None = None


def _unwrap(raw, previous):
    """The angle ``raw + 2 pi k`` closest to ``previous``."""
    return raw + TWO_PI * jnp.round((previous - raw) / TWO_PI)


def _sigma(y, previous):
    return _unwrap(jnp.arctan2(y[Q], y[K]), previous)


def _events(y, prm: Params):
    """Stop functions, positive while the run goes on: e, perigee altitude, time, re-entry."""
    e = exact.eccentricity(y)
    rp = y[P] / (1.0 + e)
    return jnp.stack([e - prm.e_stop, rp - prm.rp_stop, prm.tau_stop - y[TAU], rp - prm.r_earth])


def _cutoff_angle(y, prm: Params):
    """Half-width ``theta_c`` of the drag arc around perigee (pi when drag acts everywhere)."""
    return arc_half_width(y, prm.atmosphere, prm.cutoff)


def _align(rates, L, y, target_theta, sigma_ref, args):
    """Newton steps in ``L`` that put ``theta = L - sigma(L)`` on ``target_theta``.

    A step is taken only where ``d theta / dL = 1 - d sigma / dL > 1/2`` (so it is at most
    twice the residual): on a nearly circular orbit deep in the atmosphere drag can turn the
    line of apsides about as fast as the longitude, the perigee crossing is then
    ill-conditioned, and the Newton step (one RK4 step over it) ran off by revolutions.
    """

    def body(_, c):
        L, y = c
        sigma = _sigma(y, sigma_ref)
        resid = L - sigma - target_theta
        d = rates(L, y, args)
        e2 = y[K] ** 2 + y[Q] ** 2
        dsigma = (y[K] * d[Q] - y[Q] * d[K]) / jnp.where(e2 > 0.0, e2, 1.0)
        slope = 1.0 - dsigma
        dx = jnp.where(slope > 0.5, -resid / jnp.where(slope > 0.5, slope, 1.0), 0.0)
        return L + dx, rk4_step(rates, L, y, dx, args)

    return lax.fori_loop(0, _ALIGN_ITERATIONS, body, (L, y))


def initial_state(prm: Params):
    """State vector and longitude at the start."""
    y0 = jnp.stack([
        prm.p0, prm.e0 * jnp.cos(prm.sigma0), prm.e0 * jnp.sin(prm.sigma0), jnp.zeros_like(prm.p0),
        prm.i0, prm.node0, jnp.zeros_like(prm.p0),
    ])
    return y0, prm.sigma0 + prm.theta0


def propagate(prm: Params, config: Config, history: int = 0) -> Final:
    """Integrate the exact equations from the initial elements until a stop.

    Args:
        prm: nondimensional parameters (see [`build`][satdrag_jax.params.build]).
        config: static choices (control law, method, steps per revolution, step limit).
        history: if positive, record the state after each of the first ``history`` passes.

    Returns:
        [`Final`][satdrag_jax.propagators.exact.Final].
    """
    n_half = config.steps_per_rev // 2
    controlled = config.control != "none"
    rates = functools.partial(exact.rates_longitude, lateral=config.lateral)
    # The adaptive solver locates stops inside its own loop; the fixed schemes march passes
    # without looking for them and, when a pass would cross one, redo that pass once after the
    # loop with the stop located (under vmap a located stop in the loop costs every member
    # every pass).
    locate_in_loop = config.method == "adaptive"

    def event(y):
        return jnp.min(_events(y, prm))

    def segment(x0, x1, y0, forces, locate, live, guess=None, warm=None, method=config.method):
        """One half arc: ``(Segment, crossed, node increments or None)``; a stop is located
        only if ``locate``. ``crossed`` also flags a collocation pass that did not converge.
        ``live``: whether the member still runs (under vmap the loop's body runs for every
        member until the last one stops)."""
        args = (forces, prm.atmosphere)
        if method == "rk4":
            s = rk4_segment(rates, x0, x1, y0, n_half, args, event if locate else None)
            return s, s.hit if locate else event(s.y) <= 0.0, None
        if method == "collocation":
            # Warm (the last pass a whole arc): its increments start the iteration, which
            # saves a sweep (paper-1, 16 nodes: cold 3 sweeps 7e-11 in t, warm 2 the same).
            c = collocation_solve(rates, x0, x1, y0, args, config.collocation_nodes,
                                  config.collocation_iterations, jnp.where(warm, guess, 0.0))
            incr = c.ys - y0[:, None]
            unconverged = ~(c.residual <= _COLLOCATION_RESIDUAL)
            return Segment(x1, c.y1, jnp.array(False)), collocation_crossed(c, event) | unconverged, incr
        # A member that has stopped integrates nothing: its state (below the surface, after a
        # re-entry) made the adaptive steps collapse to the step limit, pass after pass, and
        # every member of its batch waited for them (a batch of 32 ran 55 s, its members
        # 0.2 s in all one by one).
        s = adaptive_segment(rates, x0, jnp.where(live, x1, x0), y0, args, event,
                             rtol=config.rtol, atol=config.atol)
        return s, s.hit, None

    def forces(after_perigee):
        return Forces(prm.eps, prm.cx, lift_coefficient(config.control, prm.cy, prm.c1, after_perigee), prm.cn)

    def body(c: _Carry, locate: bool, method: str = config.method) -> _Carry:
        y, L = c.y, c.L
        live = c.status == RUNNING
        e = exact.eccentricity(y)
        sigma = _sigma(y, c.sigma)
        theta_c = _cutoff_angle(y, prm)
        Lp = sigma + TWO_PI * c.m
        if not controlled:
            # The arc's ends and its split at perigee are held constant under differentiation.
            # At the ends the density is below exp(-cutoff) of the perigee's, so coasting a
            # little further or less changes nothing above round-off; the split is no switch
            # when no control acts, so it moves only the quadrature grid. Neither moves the
            # result (to the scheme's accuracy), and the nodes' sin L and cos L need no
            # tangents. A switched control keeps them: its switch at perigee is real.
            Lp, theta_c = lax.stop_gradient(Lp), lax.stop_gradient(theta_c)
        x_a = jnp.maximum(L, Lp - theta_c)
        x_mid = jnp.maximum(L, Lp)

        # 1. Coast through the drag-free part; the time stop may fall inside it.
        dtau = kepler.time_between(L - sigma, x_a - sigma, y[P], e)
        if config.time_stop:
            coast_stop = y[TAU] + dtau >= prm.tau_stop
            theta_stop = kepler.true_anomaly_at(L - sigma, prm.tau_stop - y[TAU], y[P], e)
            L_coast = jnp.where(coast_stop, theta_stop + sigma, x_a)
            y_coast = y.at[TAU].set(jnp.where(coast_stop, prm.tau_stop, y[TAU] + dtau))
        else:  # no time stop: skip solving Kepler's equation on every pass
            coast_stop = jnp.array(False)
            L_coast, y_coast = x_a, y.at[TAU].add(dtau)

        # 2. The drag arc, in two halves meeting at perigee.
        f1 = forces(False)
        colloc = method == "collocation"
        s1, crossed1, incr1 = segment(x_a, x_mid, y_coast, f1, locate, live,
                                      *((c.guess[0], c.warm) if colloc else (None, None)), method=method)
        L1, y1 = s1.x, s1.y
        if controlled:
            # The end moved onto the osculating perigee, unless the half was empty (the run
            # starts after this perigee, which is behind it: no going back) or the Newton
            # steps, which locate no stop, would carry the state past one (the second half,
            # which does, then starts from here).
            L1a, y1a = _align(rates, L1, y1, TWO_PI * c.m, sigma, (f1, prm.atmosphere))
            align1 = ~s1.hit & (L < Lp) & (event(y1a) > 0.0)
            L1 = jnp.where(align1, L1a, L1)
            y1 = jnp.where(align1, y1a, y1)
        x_b = jnp.maximum(Lp + theta_c, L1)
        f2 = forces(True)
        s2, crossed2, incr2 = segment(L1, x_b, y1, f2, locate, live,
                                      *((c.guess[1], c.warm) if colloc else (None, None)), method=method)
        L2, y2 = s2.x, s2.y
        if controlled:
            # On a full revolution the arc ends at apogee, where the control switches too.
            L2a, y2a = _align(rates, L2, y2, TWO_PI * c.m + jnp.pi, sigma, (f2, prm.atmosphere))
            # Not past a stop either (the next pass coasts to its arc and locates it there).
            align2 = (theta_c >= jnp.pi) & ~s2.hit & (event(y2a) > 0.0)
            L2 = jnp.where(align2, L2a, L2)
            y2 = jnp.where(align2, y2a, y2)

        hit1 = s1.hit
        hit2 = ~hit1 & s2.hit
        L_new = jnp.where(coast_stop, L_coast, jnp.where(hit1, L1, L2))
        y_new = jnp.where(coast_stop, y_coast, jnp.where(hit1, y1, y2))
        stopped = coast_stop | hit1 | hit2
        g = _events(y_new, prm)
        reentered = jnp.argmin(g) == 3
        bad = ~jnp.all(jnp.isfinite(y_new)) | (exact.eccentricity(y_new) >= 1.0) | (y_new[P] <= 0.0)
        n = c.n + 1
        status = jnp.where(
            bad, INVALID,
            jnp.where(stopped, jnp.where(reentered & ~coast_stop, REENTERED, STOPPED),
                      jnp.where(n >= config.max_revolutions, STEP_LIMIT, RUNNING)),
        )
        sigma_new = _sigma(y_new, sigma)
        hist = c.history
        if hist is not None:
            row = _history_row(y_new, sigma_new)
            hist = lax.dynamic_update_index_in_dim(hist, row, jnp.minimum(n, hist.shape[0] - 1), 0)
        guess, warm = c.guess, c.warm
        if colloc:
            guess = jnp.stack([incr1, incr2])
            warm = L <= Lp - theta_c  # this pass covered the whole arc
        new = _Carry(L_new, y_new, c.m + 1, sigma_new, status, n, hist, guess, warm)
        if locate:
            return new
        # A pass that crosses a stop is not taken: it is redone after the loop, stop located.
        # So is one that went bad (non-finite, e >= 1): RK4 then stops at the first step past a
        # stop, or confirms the state is invalid.
        pending = ~coast_stop & (crossed1 | crossed2 | bad)
        held = c._replace(status=jnp.array(PENDING, dtype=status.dtype))
        return jax.tree_util.tree_map(lambda a, b: jnp.where(pending, a, b), held, new)

    y0, L0 = initial_state(prm)
    m0 = jnp.ceil((prm.theta0 - _cutoff_angle(y0, prm)) / TWO_PI)
    status0 = jnp.where(prm.valid, RUNNING, INVALID)
    g0 = _events(y0, prm)
    status0 = jnp.where((status0 == RUNNING) & (jnp.min(g0) <= 0.0),
                        jnp.where(jnp.argmin(g0) == 3, REENTERED, STOPPED), status0)
    hist0 = None
    if history:
        # Row 0 is the start, row n the state after pass n.
        hist0 = jnp.full((history + 1, 8), jnp.nan).at[0].set(_history_row(y0, prm.sigma0))
    guess0 = warm0 = None
    if config.method == "collocation":
        guess0 = jnp.zeros((2, y0.shape[0], config.collocation_nodes), y0.dtype)
        warm0 = jnp.array(False)
    carry = _Carry(L0, y0, m0, prm.sigma0, status0, jnp.array(0), hist0, guess0, warm0)
    out = lax.while_loop(lambda c: c.status == RUNNING, functools.partial(body, locate=locate_in_loop), carry)
    if not locate_in_loop:
        # From the pass flagged as crossing a stop (or, for collocation, not converging) on,
        # RK4 with the stop located inside its step: usually that one pass.
        out = lax.while_loop(lambda c: c.status == RUNNING,
                             functools.partial(body, locate=True, method="rk4"),
                             out._replace(status=jnp.where(out.status == PENDING, RUNNING, out.status)))
    return Final(out.y, out.L, out.sigma, out.status, out.n, out.history)


def _history_row(y, sigma):
    e = exact.eccentricity(y)
    return jnp.stack([y[TAU], y[P], e, sigma, y[INC], y[NODE], sigma + y[DELTA], y[P] / (1.0 + e)])

