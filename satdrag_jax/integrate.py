"""Integrators: fixed-step RK4 on ``lax.scan``, an adaptive solver, Gauss collocation by
Picard iteration, and exact stop events.

Nothing here knows about satellites. A right-hand side is ``f(x, y, args) -> dy/dx`` on a 1-D
state array ``y``; an event is ``g(y) -> scalar``, positive while the integration may go on,
crossing to ``<= 0`` where it must stop. The stop is located inside the step where it happens
(re-stepped from the step start by the fixed-step scheme, read from the dense output by the
adaptive one, so the endpoint has the integrator's own accuracy), and the endpoint is
differentiated by the implicit-function theorem. Gauss collocation (:func:`collocation_solve`)
only reports whether an event has crossed at its nodes (:func:`collocation_crossed`); its
caller locates the stop with RK4.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

# Regula-falsi iterations locating the event in an RK4 step. A root next to a flat end (a
# re-entry from 1e-9 km above the surface, at perigee) needs a few stalled iterations first
# (_bracket_point): 12 left its time 2e-3 off, 16 converge it.
_REFINE_ITERATIONS = 16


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


class _Bracket(NamedTuple):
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


#: Truncation of a stalled regula-falsi point towards the midpoint, ``kappa w^2 / w0`` for a
#: bracket of width ``w`` (initially ``w0``): the ITP method's (Oliveira & Takahashi 2020).
_TRUNCATION = 0.1


def _bracket(a, ga, b, gb) -> _Bracket:
    """The bracket ``[a, b]`` with the true values ``ga = g(a) > 0 >= gb = g(b)``."""
    width = jnp.abs(b - a)
    return _Bracket(a, ga, b, gb, ga, gb, jnp.array(0), jnp.array(False),
                    jnp.where(width > 0.0, width, 1.0))


def _bracket_point(c: _Bracket):
    """The next point to try in a bracket: Illinois regula falsi, moved towards the midpoint
    after a stall.

    A root next to an end where ``g`` is nearly flat (the perigee radius falling from its
    stationary value at perigee, as ``g0 - c s^3``) puts every regula-falsi point next to
    that end, and the Illinois halving gains only a factor 2 per iteration on the ratio
    ``|g1 / g0|``: from 1e-9 km above the surface at perigee (ratio 1e7), 12 iterations left
    the bracket at [1.7e-4, 1] step lengths about a root at 4.4e-3, and the Newton step of
    :func:`locate_event`, from the flat end, landed at 0.98, 11 m below the surface. After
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


def _bracket_update(c: _Bracket, s, gm) -> _Bracket:
    """The bracket after trying the point ``s``, where ``g = gm``."""
    left = gm > 0.0  # the root lies between s and b
    # Illinois: halve the value kept at the end that stays twice in a row.
    return _Bracket(
        a=jnp.where(left, s, c.a),
        ga=jnp.where(left, gm, jnp.where(c.side == -1, 0.5 * c.ga, c.ga)),
        b=jnp.where(left, c.b, s),
        gb=jnp.where(left, jnp.where(c.side == 1, 0.5 * c.gb, c.gb), gm),
        ta=jnp.where(left, gm, c.ta), tb=jnp.where(left, c.tb, gm),
        side=jnp.where(left, 1, -1),
        stalled=jnp.abs(gm) > 0.5 * jnp.abs(jnp.where(left, c.ta, c.tb)),
        width0=c.width0,
    )


def _bracket_best(c: _Bracket):
    """The end of the bracket where ``|g|`` is the smaller, by the true values (the Illinois
    ones of an end kept several times are halved, and no longer say how near it is)."""
    return jnp.where(jnp.abs(c.ta) < jnp.abs(c.tb), c.a, c.b)


def locate_event(step: Callable, g: Callable, y0, h, iterations: int = _REFINE_ITERATIONS):
    """The fraction of a step at which ``g`` crosses zero, and the state there.

    ``step(y0, s)`` advances ``y0`` by ``s`` (``0 <= s <= h``); ``g(step(y0, 0)) > 0 >=
    g(step(y0, h))``. The root is bracketed and refined by the Illinois variant of regula falsi
    (safeguarded against stalls, :func:`_bracket_point`), then polished by one Newton step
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
        s = _bracket_point(c)
        return _bracket_update(c, s, gs(s))

    c = lax.fori_loop(0, iterations, body, _bracket(jnp.zeros_like(h), g0, h, g1))
    c = jax.tree_util.tree_map(lax.stop_gradient, c)
    a, b = c.a, c.b
    s_c = _bracket_best(c)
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


@functools.cache
def _bracketed_root_finder_class():
    """The optimistix root finder of :func:`_bracketed_root_finder` (built on first use:
    optimistix is imported only with diffrax)."""
    import optimistix as optx

    class BracketedRoot(optx.AbstractRootFinder):
        """Root of a scalar function in ``[lower, upper]`` (``options``), where it changes sign
        from positive to non-positive: :func:`_bracket_point` iterations until the bracket is
        narrower than ``atol + rtol |y|`` (or ``g`` is zero at an end)."""

        rtol: float
        atol: float
        norm: ClassVar[Callable] = jnp.abs

        def init(self, fn, y, args, options, f_struct, aux_struct, tags):
            lower = jnp.asarray(options["lower"], f_struct.dtype)
            upper = jnp.asarray(options["upper"], f_struct.dtype)
            return _bracket(lower, fn(lower, args)[0], upper, fn(upper, args)[0])

        def step(self, fn, y, args, options, state, tags):
            s = _bracket_point(state)
            gm, aux = fn(s, args)
            state = _bracket_update(state, s, gm)
            return _bracket_best(state), state, aux

        def terminate(self, fn, y, args, options, state, tags):
            narrow = jnp.abs(state.b - state.a) <= self.atol + self.rtol * jnp.abs(y)
            # A zero at the end y stands on (diffrax starts y at the step's end, where the
            # members of a batch without an event have their root: it stops them at once).
            best = _bracket_best(state)
            zero = (jnp.minimum(jnp.abs(state.ta), jnp.abs(state.tb)) == 0.0) & (y == best)
            return narrow | zero, optx.RESULTS.successful

        def postprocess(self, fn, y, aux, args, options, state, tags, result):
            return y, aux, {}

    return BracketedRoot


def _bracketed_root_finder(rtol: float, atol: float):
    """A bracketed root finder for diffrax's events: the safeguarded Illinois iteration of
    :func:`locate_event` on ``[lower, upper]``, the step in which the event changed sign, to a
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
    where it crossed, by a bracketed root finder (:func:`_bracketed_root_finder`), so the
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


def _dopri5_stages(f: Callable, x, y, h, args, k1=None):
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
    """:func:`dopri5_step` that also returns the stages (for the dense output)."""
    ks = _dopri5_stages(f, x, y, h, args, k1)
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


#: Dense output of the Dormand-Prince pair (Shampine 1986; Hairer, Norsett & Wanner, Solving
#: ODEs I, sec. II.6): ``y(x + theta h) = y + h sum_i k_i sum_j P[i][j] theta^(j+1)``, fourth
#: order in ``h``, equal to the fifth-order solution at ``theta = 1`` (each row sums to ``b_i``).
_DP5_DENSE = (
    (1.0, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432),
    (0.0, 0.0, 0.0, 0.0),
    (0.0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799),
    (0.0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072),
    (0.0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632),
    (0.0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844),
    (0.0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423),
)


def dopri5_dense(y, h, ks, s):
    """The state at ``s`` (``0 <= s <= h``) into a step of length ``h`` from ``y`` with stages
    ``ks`` (shape ``(7,) + y.shape``), by the dense output :data:`_DP5_DENSE`: no evaluation of
    the right-hand side."""
    ks = jnp.asarray(ks)
    theta = s / jnp.where(h != 0.0, h, 1.0)
    powers = jnp.stack([theta, theta * theta, theta ** 3, theta ** 4])
    coef = jnp.asarray(_DP5_DENSE, ks.dtype) @ powers
    return y + h * jnp.tensordot(coef, ks, axes=1)


class AdaptiveSolution(NamedTuple):
    """Outcome of :func:`solve_adaptive`.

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
    """

    x: jnp.ndarray
    y: jnp.ndarray
    hit: jnp.ndarray
    finished: jnp.ndarray
    steps: jnp.ndarray
    samples: jnp.ndarray | None
    failed: jnp.ndarray  # the step size fell below round-off (or the state stayed non-finite)


def solve_adaptive(
    f: Callable, x0, x1, y0, args, event: Callable, h0, rtol=1e-9, atol=1e-12,
    max_steps: int = 10000, samples=None, refine_iterations: int = 6, max_step=jnp.inf,
    error_weights=None,
) -> AdaptiveSolution:
    """Integrate ``dy/dx = f`` with adaptive Dormand-Prince 5(4) steps until ``event <= 0`` or ``x1``.

    The step size follows the usual controller (safety 0.9, exponent 1/5, growth within
    [0.2, 5]) on the RMS norm of the error scaled by ``atol + rtol |y|``, after an accepted
    step bounded by Gustafsson's predictive controller, which follows the error's trend from
    the previous accepted step (fewer rejected steps on a solution that speeds up). The step sizes are
    held constant under differentiation (the derivative is that of the discrete scheme on its
    grid). The event is checked after each accepted step and located inside that step by
    :func:`locate_event` on the step's fourth-order dense output, so the end point has the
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

    Returns:
        :class:`AdaptiveSolution`.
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
             jnp.asarray(0.0, x_dtype))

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
        # from step to step, which the plain controller keeps meeting with a rejected step:
        # paper-1 averaged took 22 attempts for 13 accepted steps, now 14.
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
                            c.out if n_samples else None, c.bad)


# -- Gauss-Legendre collocation with Picard iteration ---------------------------------------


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
    """A collocation solve over ``[x0, x1]`` (see :func:`collocation_solve`).

    Attributes:
        x0, x1: the segment.
        y0: initial state.
        nodes: abscissae of the Gauss nodes, ``(n,)``.
        ys: states at the nodes, ``(d, n)`` (component-major: see :func:`collocation_solve`).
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
    # layout, strided by d, was 5.7x slower for a batch of 1024 (2 sweeps, n = 16).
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
