"""The adaptive Dormand-Prince 5(4) solver, with dense output and stop events.

It integrates the averaged models on the slow time scale: error-controlled steps under a
relative tolerance, a stop located in the step where it occurs by the dense output (no extra
evaluation of the right-hand side), optional samples at given times, and the endpoint
differentiated by the implicit-function theorem.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import lax

from .events import locate_event

# Dormand & Prince (1980) RK5(4)7M: fifth-order solution, fourth-order embedded estimate.
_DP5_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_DP5_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_DP5_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0)
_DP5_E = (  # b - b_hat: the local error estimate
    35 / 384 - 5179 / 57600, 0.0, 500 / 1113 - 7571 / 16695, 125 / 192 - 393 / 640,
    -2187 / 6784 + 92097 / 339200, 11 / 84 - 187 / 2100, -1 / 40,
)


def _dp5_matrix():
    """The Dormand-Prince coefficients ``a`` as a full 7 x 7 lower-triangular matrix."""
    a = np.zeros((7, 7))
    for i, row in enumerate(_DP5_A):
        a[i, : len(row)] = row
    return a


_DP5_A_FULL = _dp5_matrix()


_DP5_DENSE = (
    (1.0, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432),
    (0.0, 0.0, 0.0, 0.0),
    (0.0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799),
    (0.0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072),
    (0.0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632),
    (0.0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844),
    (0.0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423),
)
"""Dense output of the Dormand-Prince pair (Shampine 1986; Hairer, Norsett & Wanner, Solving
ODEs I, sec. II.6): ``y(x + theta h) = y + h sum_i k_i sum_j P[i][j] theta^(j+1)``, fourth
order in ``h``, equal to the fifth-order solution at ``theta = 1`` (each row sums to ``b_i``).
"""


def dopri5_stages(f: Callable, x, y, h, args, k1=None):
    """The seven Dormand-Prince stages ``k_i`` of a step (the last at the new solution).

    Returns an array of shape ``(7,) + y.shape``. The stages are a ``fori_loop`` over one
    traced copy of ``f``: unrolled, the six calls put six copies of the right-hand side (and
    of its derivative) into the compiled program, and compilation time grew with them.
    """
    k1 = f(x, y, args) if k1 is None else k1
    dtype = jnp.result_type(y, k1, h)
    ks = jnp.zeros((7,) + jnp.shape(y), dtype).at[0].set(k1)
    a, c = jnp.asarray(_DP5_A_FULL, dtype), jnp.asarray(_DP5_C, dtype)

    def stage(i, ks):
        yi = y + h * jnp.tensordot(a[i], ks, axes=1)
        return ks.at[i].set(f(x + c[i] * h, yi, args))

    return lax.fori_loop(1, 7, stage, ks)


def _dopri5_step(f: Callable, x, y, h, args, k1=None):
    """[`dopri5_step`][satdrag_jax.integrate.dopri.dopri5_step] that also returns the stages (for the dense output)."""
    ks = dopri5_stages(f, x, y, h, args, k1)
    # The seventh stage is evaluated at the fifth-order solution itself (b = a[6]).
    y_new = y + h * jnp.tensordot(jnp.asarray(_DP5_B, ks.dtype), ks, axes=1)
    err = h * jnp.tensordot(jnp.asarray(_DP5_E, ks.dtype), ks, axes=1)
    return y_new, err, ks


def dopri5_step(f: Callable, x, y, h, args, k1=None):
    """One Dormand-Prince 5(4) step: ``(y_new, error_estimate, f(x + h, y_new))``.

    ``k1 = f(x, y)`` may be passed in (first same as last: the previous step's last stage).
    """
    y_new, err, ks = _dopri5_step(f, x, y, h, args, k1)
    return y_new, err, ks[-1]


def dopri5_dense(y, h, ks, s):
    """The state at ``s`` (``0 <= s <= h``) into a step of length ``h`` from ``y`` with stages
    ``ks`` (shape ``(7,) + y.shape``), by the dense output ``_DP5_DENSE``: no evaluation of
    the right-hand side."""
    ks = jnp.asarray(ks)
    theta = s / jnp.where(h != 0.0, h, 1.0)
    powers = jnp.stack([theta, theta * theta, theta ** 3, theta ** 4])
    coef = jnp.asarray(_DP5_DENSE, ks.dtype) @ powers
    return y + h * jnp.tensordot(coef, ks, axes=1)


class AdaptiveSolution(NamedTuple):
    """Outcome of [`solve_adaptive`][satdrag_jax.integrate.dopri.solve_adaptive].

    Attributes:
        x: where the integration ended (the event, ``x1``, or where it gave up).
        y: state there.
        hit: whether the event stopped it.
        finished: whether it ended at the event or at ``x1`` (false: step limit or a
            non-finite state).
        steps: accepted steps.
        samples: states at the requested sample points (NaN past the end), or ``None``.
        failed: whether it gave up because the step size fell below round-off of ``x``
            (the solution changes faster than ``x`` resolves, or stays non-finite).
        step_ends: with ``record_steps``, the end of each accepted step in order, padded
            with NaN (``(record_steps,)``); otherwise ``None``.
    """

    x: jnp.ndarray
    y: jnp.ndarray
    hit: jnp.ndarray
    finished: jnp.ndarray
    steps: jnp.ndarray
    samples: jnp.ndarray | None
    failed: jnp.ndarray  # the step size fell below round-off (or the state stayed non-finite)
    step_ends: jnp.ndarray | None = None


def solve_adaptive(
    f: Callable, x0, x1, y0, args, event: Callable, h0, rtol=1e-9, atol=1e-12,
    max_steps: int = 10000, samples=None, refine_iterations: int = 6, max_step=jnp.inf,
    error_weights=None, record_steps: int = 0,
) -> AdaptiveSolution:
    """Integrate ``dy/dx = f`` with adaptive Dormand-Prince 5(4) steps until ``event <= 0`` or ``x1``.

    The step size follows the usual controller (safety 0.9, exponent 1/5, growth within
    [0.2, 5]) on the RMS norm of the error scaled by ``atol + rtol |y|``, after an accepted
    step bounded by Gustafsson's predictive controller, which follows the error's trend from
    the previous accepted step (fewer rejected steps on a solution that speeds up). The step sizes are
    held constant under differentiation (the derivative is that of the discrete scheme on its
    grid). The event is checked after each accepted step and located inside that step by
    [`locate_event`][satdrag_jax.integrate.events.locate_event] on the step's fourth-order dense output, so the end point has the
    accuracy of one step and the implicit-function derivative. Steps are shortened to land
    exactly on the sample points, where the state is recorded.

    Args:
        f: right-hand side ``f(x, y, args)``.
        x0, x1: span (``x1 > x0``; ``x1`` may be very large when only the event ends it).
        y0: initial state.
        args: passed to ``f``.
        event: ``g(y)``, a scalar or a vector of stop functions, positive while the
            integration goes on; it stops where the first one reaches zero.
        h0: first trial step.
        rtol, atol: tolerances.
        max_steps: static bound on attempted steps.
        samples: optional increasing 1-D array of sample points in ``[x0, x1]``.
        error_weights: optional per-component weights of the error norm (0 leaves a
            component out of the step-size control, e.g. an angle recovered afterwards).
        max_step: upper bound on the step (keeps a nearly constant solution from taking a step
            so long that the error estimate, built from rates at its start, misjudges it).
        refine_iterations: static; regula-falsi iterations locating the event before the
            final Newton step (the event is smooth across one step, so few are needed).
        record_steps: static; keep the end of each of the first ``record_steps`` accepted
            steps (a grid for [`solve_on_grid`][satdrag_jax.integrate.dopri.solve_on_grid]).

    Returns:
        [`AdaptiveSolution`][satdrag_jax.integrate.dopri.AdaptiveSolution].
    """
    def events(y):
        return jnp.atleast_1d(event(y))

    def event_min(y):
        return jnp.min(events(y))

    n_samples = 0 if samples is None else samples.shape[0]
    sample_pts = jnp.full((1,), jnp.inf) if samples is None else jnp.concatenate([samples, jnp.full((1,), jnp.inf)])
    sample_out = jnp.full((max(n_samples, 1), y0.shape[0]), jnp.nan)
    x_dtype = jnp.result_type(float)

    class C(NamedTuple):
        x: jnp.ndarray
        y: jnp.ndarray
        ks: jnp.ndarray  # stages of the last accepted step (ks[-1] = f(x, y))
        h: jnp.ndarray
        x_prev: jnp.ndarray
        y_prev: jnp.ndarray
        h_prev: jnp.ndarray
        n: jnp.ndarray
        accepted: jnp.ndarray
        hit: jnp.ndarray
        done: jnp.ndarray
        bad: jnp.ndarray
        j: jnp.ndarray
        out: jnp.ndarray
        err_prev: jnp.ndarray  # error norm of the last accepted step
        ends: jnp.ndarray  # ends of the accepted steps (record_steps)

    # A sample at x0 is the initial state.
    j0 = jnp.array(0)
    out0 = sample_out
    if n_samples:
        at_start = sample_pts[0] <= x0
        out0 = jnp.where(at_start, sample_out.at[0].set(y0), sample_out)
        j0 = jnp.where(at_start, 1, 0)
    x0 = jnp.asarray(x0, x_dtype)
    start_hit = event_min(y0) <= 0.0
    h0 = jnp.minimum(h0, max_step)
    k0 = f(x0, y0, args)
    ks0 = jnp.zeros((7,) + jnp.shape(k0), k0.dtype).at[-1].set(k0)
    init = C(x0, y0, ks0, jnp.asarray(h0, x_dtype), x0, y0, jnp.asarray(h0, x_dtype), jnp.array(0),
             jnp.array(0), start_hit, start_hit, jnp.array(False), j0, out0,
             jnp.asarray(0.0, x_dtype), jnp.full((max(record_steps, 1),), jnp.nan, x_dtype))

    def body(c: C) -> C:
        target = jnp.minimum(x1, sample_pts[c.j])
        h_try = jnp.minimum(c.h, target - c.x)
        clamped = h_try < c.h
        y_new, err, ks_new = _dopri5_step(f, c.x, c.y, h_try, args, c.ks[-1])
        scale = atol + rtol * jnp.maximum(jnp.abs(c.y), jnp.abs(y_new))
        ratio = err / scale if error_weights is None else err / scale * error_weights
        norm = jnp.sqrt(jnp.mean(ratio ** 2))
        finite = jnp.all(jnp.isfinite(y_new)) & jnp.isfinite(norm)
        accept = (norm <= 1.0) & finite
        factor = jnp.where(norm > 0.0, 0.9 * jnp.where(norm > 0.0, norm, 1.0) ** -0.2, 5.0)
        # Gustafsson's predictive controller (as in Hairer & Wanner's RADAU5) once a step has
        # been accepted before: it extrapolates the trend of the error from the last accepted
        # step. A slow decay that speeds up (the averaged models near the end) grows the error
        # from step to step, which the plain controller keeps meeting with a rejected step
        # (on paper-1 averaged it rejects 9 of 22 attempts; this controller 1 of 14).
        safe_norm = jnp.where(norm > 0.0, norm, 1.0)
        trend = 0.9 * (h_try / c.h_prev) * (c.err_prev / safe_norm ** 2) ** 0.2
        predict = accept & (c.accepted > 0) & (norm > 0.0) & (c.err_prev > 0.0)
        factor = jnp.where(predict, jnp.minimum(factor, trend), factor)
        factor = jnp.where(finite, jnp.clip(factor, 0.2, 5.0), 0.2)
        h_next = jnp.where(accept & clamped, jnp.maximum(c.h, h_try * factor), h_try * factor)
        h_next = lax.stop_gradient(jnp.minimum(h_next, max_step))
        x_new = jnp.where(h_try == target - c.x, target, c.x + h_try)  # land exactly on targets
        hit = accept & (event_min(y_new) <= 0.0)
        landed = accept & ~hit & (x_new == sample_pts[c.j])
        out = c.out
        if n_samples:
            out = jnp.where(landed, out.at[jnp.minimum(c.j, n_samples - 1)].set(y_new), out)
        n = c.n + 1
        ended = accept & ~hit & (x_new >= x1)
        # A rejected step (too large an error, or non-finite) is retried smaller; one that
        # would shrink below round-off of x ends the run: the solution changes faster than x
        # can resolve (rates that are finite but absurd, e.g. eps = 1e300), or stays
        # non-finite. Before, such a run spent its step budget at h -> 0 and said step limit.
        bad = ~accept & (h_try * 0.2 <= 1e-14 * jnp.maximum(jnp.abs(c.x), 1.0))
        return C(
            x=jnp.where(accept, x_new, c.x), y=jnp.where(accept, y_new, c.y),
            ks=jnp.where(accept, ks_new, c.ks), h=h_next,
            x_prev=jnp.where(accept, c.x, c.x_prev), y_prev=jnp.where(accept, c.y, c.y_prev),
            h_prev=jnp.where(accept, h_try, c.h_prev), n=n, accepted=c.accepted + accept,
            hit=hit, done=hit | ended | bad | (n >= max_steps), bad=bad,
            j=c.j + landed, out=out,
            err_prev=lax.stop_gradient(jnp.where(accept, norm, c.err_prev)),
            ends=(c.ends if not record_steps else lax.stop_gradient(jnp.where(
                accept & ~hit & (c.accepted < record_steps),
                c.ends.at[jnp.minimum(c.accepted, record_steps - 1)].set(x_new), c.ends))),
        )

    c = lax.while_loop(lambda c: ~c.done, body, init)

    def refine(_):
        # Locate the component that crossed first (by linear interpolation across the step):
        # it is smooth, where the minimum over the components may have a kink in the step.
        g0, g1 = events(c.y_prev), events(c.y)
        crossed = g1 <= 0.0
        frac = jnp.where(crossed, g0 / jnp.where(crossed, g0 - g1, 1.0), jnp.inf)
        j = jnp.argmin(frac)
        # On the crossing step's fourth-order dense output, from the stages the loop kept: no
        # evaluation of f. Re-stepping from the step start cost a whole step per iteration and
        # a copy of f per call site: 5x the run time and the compile time of the averaged
        # model's batch.
        s, y = locate_event(lambda yy, s: dopri5_dense(yy, c.h_prev, c.ks, s),
                            lambda yy: events(yy)[j], c.y_prev, c.h_prev,
                            iterations=refine_iterations)
        return c.x_prev + s, y

    def keep(_):
        return c.x, c.y

    x_end, y_end = lax.cond(c.hit & ~start_hit, refine, keep, None)
    finished = (c.hit | (c.x >= x1)) & ~c.bad
    return AdaptiveSolution(x_end, y_end, c.hit, finished, c.accepted,
                            c.out if n_samples else None, c.bad,
                            c.ends if record_steps else None)


MAX_SUBSTEPS = 65536
"""Most equal steps [`solve_on_grid`][satdrag_jax.integrate.dopri.solve_on_grid] splits one interval into where a single step
leaves the state non-finite."""


def solve_on_grid(f: Callable, grid, y0, args, event: Callable,
                  refine_iterations: int = 6) -> AdaptiveSolution:
    """Integrate ``dy/dx = f`` with one Dormand-Prince 5(4) step per interval of ``grid``.

    The grid does not move when anything the solution depends on changes, so the solution is
    a smooth function of the parameters of ``f`` (as smooth as ``f`` itself): the cost of a
    fit evaluated on it has no jumps where an adaptive step would have been accepted or
    rejected, and its forward-mode derivative is the derivative of that cost. Choose the grid
    from an adaptive solve ([`solve_adaptive`][satdrag_jax.integrate.dopri.solve_adaptive] with
    ``record_steps``) and check the answer against one. Repeated points are zero-length steps
    that change nothing, so a grid padded with its last point to a fixed length serves every
    grid up to that length without a new compilation.

    The event is checked after each step and located inside the step where it first reaches
    zero as [`solve_adaptive`][satdrag_jax.integrate.dopri.solve_adaptive] locates it (dense
    output, implicit-function derivative); the steps after it change nothing. An interval
    whose single step leaves the state non-finite (the step crosses a decay's last plunge,
    where the rates grow without bound) is split into 2, 4, ... equal steps, up to
    [`MAX_SUBSTEPS`][satdrag_jax.integrate.dopri.MAX_SUBSTEPS]; the result is then smooth
    wherever the number of splits stays the same.

    Args:
        f: right-hand side ``f(x, y, args)``.
        grid: the step ends, ``(n,)``, non-decreasing, ``grid[0]`` the start.
        y0: the state at ``grid[0]``.
        args: passed to ``f``.
        event: ``g(y)``, a scalar or a vector of stop functions, positive while the
            integration goes on.
        refine_iterations: static; regula-falsi iterations locating the event.

    Returns:
        [`AdaptiveSolution`][satdrag_jax.integrate.dopri.AdaptiveSolution]: ``samples`` holds the
        state at every grid point, ``(n, len(y0))``, NaN after the event; ``steps`` the grid
        steps of non-zero length taken up to the event; ``failed`` whether the state became non-finite.
    """
    grid = jnp.asarray(grid)

    def events(y):
        return jnp.atleast_1d(event(y))

    start_hit = jnp.min(events(y0)) <= 0.0
    k0 = f(grid[0], y0, args)
    ks0 = jnp.zeros((7,) + jnp.shape(k0), k0.dtype).at[-1].set(k0)

    class C(NamedTuple):
        y: jnp.ndarray
        ks: jnp.ndarray  # stages of the last step taken (ks[-1] = f(x, y))
        done: jnp.ndarray
        hit: jnp.ndarray
        bad: jnp.ndarray
        steps: jnp.ndarray
        x_hit: jnp.ndarray  # the step in which the event was met: start, state, length, stages
        y_hit: jnp.ndarray
        h_hit: jnp.ndarray
        ks_hit: jnp.ndarray

    class Sub(NamedTuple):  # equal steps over one interval, up to the event
        y: jnp.ndarray
        ks: jnp.ndarray
        hit: jnp.ndarray
        bad: jnp.ndarray
        x_hit: jnp.ndarray
        y_hit: jnp.ndarray
        h_hit: jnp.ndarray
        ks_hit: jnp.ndarray

    def interval(xa, h, y, ks, n):
        """``n`` equal steps over ``[xa, xa + h]`` from ``y``, stopping at the event."""
        hs = h / n

        def one(i, s: Sub) -> Sub:
            x = xa + i * hs
            y_new, _, ks_new = _dopri5_step(f, x, s.y, hs, args, s.ks[-1])
            live = ~s.hit & ~s.bad
            bad = live & ~jnp.all(jnp.isfinite(y_new))
            hit = live & ~bad & (jnp.min(events(y_new)) <= 0.0)
            go = live & ~hit & ~bad
            return Sub(jnp.where(go, y_new, s.y), jnp.where(go, ks_new, s.ks), s.hit | hit,
                       s.bad | bad, jnp.where(hit, x, s.x_hit), jnp.where(hit, s.y, s.y_hit),
                       jnp.where(hit, hs, s.h_hit), jnp.where(hit, ks_new, s.ks_hit))

        init = Sub(y, ks, jnp.array(False), jnp.array(False), xa, y, jnp.zeros_like(h), ks)
        return lax.fori_loop(0, n, one, init)

    def advance(c: C, ends):
        xa, xb = ends
        h = xb - xa
        take = ~c.done
        # One step per interval; where it leaves the state non-finite (a step across the
        # last plunge of a decay, say), the interval is split into 2, 4, ... equal steps.
        sub = interval(xa, h, c.y, c.ks, 1)

        def split(state):
            n, _ = state
            return 2 * n, interval(xa, h, c.y, c.ks, 2 * n)

        _, sub = lax.while_loop(lambda st: take & st[1].bad & (st[0] < MAX_SUBSTEPS), split,
                                (jnp.array(1), sub))
        bad = take & sub.bad
        hit = take & ~bad & sub.hit
        go = take & ~hit & ~bad
        out = jnp.where(go, sub.y, jnp.nan)
        new = C(
            y=jnp.where(take & ~bad, sub.y, c.y), ks=jnp.where(take & ~bad, sub.ks, c.ks),
            done=c.done | hit | bad, hit=c.hit | hit, bad=c.bad | bad,
            steps=c.steps + (take & (h > 0.0)), x_hit=jnp.where(hit, sub.x_hit, c.x_hit),
            y_hit=jnp.where(hit, sub.y_hit, c.y_hit), h_hit=jnp.where(hit, sub.h_hit, c.h_hit),
            ks_hit=jnp.where(hit, sub.ks_hit, c.ks_hit),
        )
        return new, out

    def body(c: C, ends):
        # A zero-length interval (the padding of a grid to its compiled length) changes
        # nothing: skipped, not stepped, so padding costs no evaluations of ``f`` (the branch
        # is a real one wherever the grid is not batched, as under jacfwd's tangents).
        xa, xb = ends
        return lax.cond(xb > xa, advance, lambda c_, _: (c_, jnp.where(c_.done, jnp.nan, c_.y)),
                        c, ends)

    init = C(y0, ks0, start_hit, start_hit, jnp.array(False), jnp.array(0), grid[0], y0,
             jnp.zeros_like(grid[0]), ks0)
    c, states = lax.scan(body, init, (grid[:-1], grid[1:]))
    states = jnp.concatenate([jnp.where(start_hit, jnp.nan, y0)[None], states])

    def refine(_):
        g0 = events(c.y_hit)
        g1 = events(dopri5_dense(c.y_hit, c.h_hit, c.ks_hit, c.h_hit))
        crossed = g1 <= 0.0
        frac = jnp.where(crossed, g0 / jnp.where(crossed, g0 - g1, 1.0), jnp.inf)
        j = jnp.argmin(frac)
        s, y = locate_event(lambda yy, s: dopri5_dense(yy, c.h_hit, c.ks_hit, s),
                            lambda yy: events(yy)[j], c.y_hit, c.h_hit,
                            iterations=refine_iterations)
        return c.x_hit + s, y

    def keep(_):
        return grid[-1], c.y

    located = c.hit & ~start_hit
    x_end, y_end = lax.cond(located, refine, keep, None)
    x_end = jnp.where(start_hit, grid[0], x_end)
    finished = (c.hit | ~c.done) & ~c.bad
    return AdaptiveSolution(x_end, y_end, c.hit, finished, c.steps, states, c.bad)
