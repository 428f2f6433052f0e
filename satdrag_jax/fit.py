"""Nonlinear least squares: the model-independent core of fitting a decay to observations.

:func:`least_squares` minimises ``0.5 * ||r(x)||**2`` for a JAX-traceable residual
``r: R^n -> R^m`` (a model's prediction minus the observations, weighted) and returns the
minimiser with its Gauss-Newton uncertainties in a :class:`FitResult`. It knows nothing about
satellites: the model wiring lives with the models.

Parameters that must stay positive (a scale height ``H_km``, a ballistic factor ``eps``) are
best fitted as logarithms relative to a reference, ``x = log(value / value0)``
(:class:`LogTransform`): the problem becomes scale-free (``x`` of order one whatever the
units), positivity holds by construction, and a start a factor of several away is only a
shift of order one in ``x``. :func:`propagate_covariance` carries the covariance of ``x`` to
any function of it (the physical values, a predicted re-entry date) by the delta method.

:func:`fit` is the model-facing fit built on it: a scenario's model (by default the averaged
one) started from the first observation, compared with the observed eccentricity and perigee
height at every epoch, the parameters (by default the scale height ``H_km`` and the density
level ``eps``) adjusted, and the re-entry predicted; :func:`plot_fit` draws it. With
``density_history`` it also fits a smooth density factor in time (a spline, regularised) and
reports it beside the 81-day mean F10.7 (:class:`DensityHistory`).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

__all__ = [
    "DEFAULT_PARAMS",
    "DENSITY_KNOTS_PER_YEAR",
    "DENSITY_SIGMA_FLOOR",
    "DENSITY_TOL",
    "METHODS",
    "REENTRY_ALTITUDE_KM",
    "DecayFit",
    "DensityHistory",
    "FitResult",
    "LogTransform",
    "TimingResiduals",
    "default_smoothing",
    "fit",
    "fit_scenario",
    "least_squares",
    "plot_fit",
    "propagate_covariance",
    "start_estimate",
    "timing_residuals",
]

#: Minimisers offered by :func:`least_squares`.
METHODS = ("lm", "lbfgs")

# Stop reasons (the solver's status codes) and what they mean.
_RUNNING, _DECREMENT, _STEP, _PERFECT, _MAX_ITER, _STALLED, _NONFINITE = range(7)
_MESSAGES = {
    _DECREMENT: "converged: a Gauss-Newton step would lower the cost by less than tol (relative)",
    _STEP: "converged: the step is below tol relative to |x|",
    _PERFECT: "converged: the residual is zero",
    _MAX_ITER: "not converged: max_iter iterations reached",
    _STALLED: "not converged: no step lowers the cost any more, yet the Gauss-Newton test fails",
    _NONFINITE: "not converged: the residual at x0 is not finite",
}
_CONVERGED = (_DECREMENT, _STEP, _PERFECT)

_EPS = float(jnp.finfo(jnp.float64).eps)
#: Initial Levenberg-Marquardt damping, relative to the scaled curvature (Madsen, Nielsen
#: and Tingleff, "Methods for non-linear least squares problems", 2004, Sec. 3.2: 1e-6 for
#: a start believed good, 1e-3 or 1 otherwise; the damping adapts within a few steps).
_MU0 = 1e-3


class FitResult(NamedTuple):
    """Result of :func:`least_squares`.

    Attributes:
        x: the minimiser, shape ``(n,)`` (in the caller's parameters, not the scaled ones).
        cost: ``0.5 * ||r(x)||**2``.
        iterations: iterations taken (Levenberg-Marquardt: trial steps, each one residual
            and one forward-mode Jacobian; L-BFGS: optax updates).
        converged: whether a convergence test was met (see ``message``).
        residual: ``r(x)``, shape ``(m,)``.
        jacobian: ``dr/dx`` at ``x``, shape ``(m, n)``.
        covariance: ``s**2 (J^T J)^-1``, shape ``(n, n)``, with ``s**2 = ||r||**2 / (m - n)``
            the residual variance estimate (so weights need only be right relative to each
            other); NaN when ``m <= n``.
        stderr: ``sqrt(diag(covariance))``, the 1-sigma uncertainties of ``x``.
        message: why the solver stopped, and any warning about the uncertainties.
    """

    x: jax.Array
    cost: jax.Array
    iterations: int
    converged: bool
    residual: jax.Array
    jacobian: jax.Array
    covariance: jax.Array
    stderr: jax.Array
    message: str


def least_squares(
    residual_fn: Callable[..., jax.Array],
    x0: Any,
    *,
    args: Sequence[Any] = (),
    scale: Any = None,
    max_iter: int = 200,
    tol: float = 1e-10,
    method: str = "lm",
) -> FitResult:
    """Minimise ``0.5 * ||residual_fn(x, *args)||**2`` over ``x`` in R^n.

    The default method, ``"lm"``, is Levenberg-Marquardt with Jacobians from
    ``jax.jacfwd``. It suits the fits this library does: a few parameters (n = 2 to 5), many
    residuals (m of hundreds), a smooth model. Forward mode costs n tangent passes per
    Jacobian whatever m is, and it differentiates through ``lax.while_loop`` (an
    event-terminated integration), which reverse mode cannot. Gauss-Newton steps use the
    curvature ``J^T J`` that the uncertainties need anyway and converge quadratically on
    small-residual problems; the damping (Moré's column scaling, so the steps do not depend
    on the parameters' units, and Nielsen's update of the damping from the gain ratio) makes
    them safe from a poor start. Optax has no Levenberg-Marquardt; steps are applied with
    ``optax.apply_updates``.

    ``"lbfgs"`` is ``optax.lbfgs`` with its zoom (strong Wolfe) line search on the cost,
    from reverse-mode gradients: for many parameters, where n Jacobian columns cost more
    than one gradient. It needs ``residual_fn`` to be reverse-differentiable.

    Stopping (``tol``): the main test is that the Gauss-Newton model predicts less than
    ``tol * cost`` further decrease: ``0.5 ||P_J r||**2 <= tol * 0.5 ||r||**2``, with
    ``P_J`` the projection on the columns of ``J``. It is scale-free, and the remaining
    Gauss-Newton step measured in standard errors is at most ``sqrt(tol * (m - n))``: 2e-4
    for the default 1e-10 and m = 400, far inside the quoted uncertainty. Also: an accepted
    step shorter than ``tol * (|x| + tol)`` (how zero-residual problems stop), a zero
    residual, ``max_iter``, or (not converged) no representable step lowering the cost.

    Args:
        residual_fn: ``residual_fn(x, *args) -> r``, ``x`` of shape ``(n,)``, ``r`` of shape
            ``(m,)``; traceable by JAX (``"lm"``: forward-differentiable). Residuals should
            be weighted (divided by each observation's uncertainty, or by a per-quantity
            scale) so they are comparable; a non-finite residual at a trial point just
            rejects that step.
        x0: start, shape ``(n,)``. Pre-scale or log-transform the parameters
            (:class:`LogTransform`) so that ``x`` is of order one.
        args: extra arguments of ``residual_fn``, traced: passing the observations here
            rather than closing over them lets a second fit with other data reuse the
            compiled solver (it is compiled per ``residual_fn``, ``method`` and shapes).
        scale: typical magnitude of each ``x`` (shape ``(n,)`` or scalar; default 1): the
            solver works in ``x / scale``. ``"lm"`` is invariant to it except through the
            step test; ``"lbfgs"`` benefits from it.
        max_iter: most iterations.
        tol: relative tolerance of the stopping tests (above).
        method: ``"lm"`` or ``"lbfgs"``.

    Returns:
        A :class:`FitResult`; ``stderr`` is from the Gauss-Newton curvature at ``x``.

    Raises:
        ValueError: bad ``method``, ``max_iter``, ``tol``, or shapes.
    """
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: must be one of {', '.join(METHODS)}")
    if not (isinstance(max_iter, (int, np.integer)) and max_iter >= 1):
        raise ValueError(f"max_iter = {max_iter!r}: must be an integer >= 1")
    if not (float(tol) > 0.0):
        raise ValueError(f"tol = {tol!r}: must be positive")
    x0 = jnp.asarray(x0, dtype=jnp.float64)
    if x0.ndim != 1 or x0.shape[0] == 0:
        raise ValueError(f"x0 has shape {x0.shape}: must be a non-empty vector (n,)")
    scale_arr = jnp.broadcast_to(
        jnp.asarray(1.0 if scale is None else scale, dtype=jnp.float64), x0.shape
    )
    if not bool(jnp.all(scale_arr > 0.0)):
        raise ValueError(f"scale = {scale!r}: must be positive")
    out = _solve(residual_fn, method, x0, tuple(args), scale_arr, max_iter, float(tol))
    x, cost, it, status, r, jac, cov, cond = out
    status = int(status)
    m, n = jac.shape
    message = _MESSAGES[status]
    if m <= n:
        message += f"; no uncertainties: {m} residuals for {n} parameters"
    elif not float(cond) < 1.0 / np.sqrt(_EPS):  # cov ~ cond^2: no digit left beyond this
        message += f"; the Jacobian is nearly rank-deficient (condition {float(cond):.1e}): "
        message += "the parameters are not all determined and stderr is unreliable"
    return FitResult(
        x=x,
        cost=cost,
        iterations=int(it),
        converged=status in _CONVERGED,
        residual=r,
        jacobian=jac,
        covariance=cov,
        stderr=jnp.sqrt(jnp.diag(cov)),
        message=message,
    )


@functools.partial(jax.jit, static_argnames=("residual_fn", "method"))
def _solve(residual_fn, method, x0, args, scale, max_iter, tol):
    """One jit boundary for the whole fit: the iterations and the uncertainties."""

    def fz(z):  # the residual in the scaled variables z = x / scale
        return residual_fn(z * scale, *args)

    r_shape = jax.eval_shape(fz, x0).shape  # at trace time only: no cost per call
    if len(r_shape) != 1:
        raise ValueError(f"residual_fn returns shape {r_shape}: must be a vector (m,)")
    solver = _levenberg_marquardt if method == "lm" else _lbfgs
    z, r, jac_z, lin, it, status = solver(fz, x0 / scale, max_iter, tol)
    m, n = jac_z.shape
    # cov = s^2 (J^T J)^-1 for J = dr/dx = Js diag(d / scale), from the SVD of the
    # column-scaled Jacobian Js = U diag(sigma) V^T: (Js^T Js)^-1 = V diag(sigma^-2) V^T.
    # This keeps the accuracy that forming J^T J would square away.
    s2 = jnp.sum(r**2) / (m - n) if m > n else jnp.nan
    c = scale / lin.d
    cov = s2 * c[:, None] * ((lin.vt.T / lin.sigma**2) @ lin.vt) * c[None, :]
    cond = lin.sigma[0] / lin.sigma[-1]  # of the equilibrated Jacobian: unit-free
    return z * scale, 0.5 * jnp.sum(r**2), it, status, r, jac_z / scale, cov, cond


def _value_and_jacfwd(f, x):
    """``(f(x), df/dx)``: n forward-mode tangents, the primal computed once (as jacfwd)."""
    basis = jnp.eye(x.shape[0], dtype=x.dtype)
    r, jac = jax.vmap(lambda v: jax.jvp(f, (x,), (v,)), out_axes=(None, -1))(basis)
    return r, jac


class _Linearisation(NamedTuple):
    """The column-scaled Jacobian ``Js = J / d`` of the residual, as its thin SVD."""

    d: jax.Array  # column scales (Moré): running max of the Jacobian's column norms
    u: jax.Array
    sigma: jax.Array
    vt: jax.Array


def _linearise(jac, d_prev):
    d = jnp.maximum(d_prev, jnp.linalg.norm(jac, axis=0))
    d = jnp.where(d > 0.0, d, 1.0)  # a parameter with no effect: leave it unscaled
    u, sigma, vt = jnp.linalg.svd(jac / d, full_matrices=False)
    return _Linearisation(d, u, sigma, vt)


def _gn_decrement(r, lin):
    """``0.5 ||P_J r||**2``: the decrease a full Gauss-Newton step would give (linear model).

    ``P_J = U U^T`` projects on the columns of J (the column scaling does not change them);
    directions with a negligible singular value are left out, as a rank-revealing solve would.
    """
    rank_ok = lin.sigma > lin.sigma[0] * _EPS * max(lin.u.shape)
    return 0.5 * jnp.sum(jnp.where(rank_ok, lin.u.T @ r, 0.0) ** 2)


def _first_status(cost, r, jac, lin, tol):
    return jnp.select(
        [
            ~jnp.isfinite(cost) | ~jnp.all(jnp.isfinite(jac)),
            cost == 0.0,
            _gn_decrement(r, lin) <= tol * cost,
        ],
        [_NONFINITE, _PERFECT, _DECREMENT],
        _RUNNING,
    )


class _LMState(NamedTuple):
    z: jax.Array
    r: jax.Array
    jac: jax.Array
    lin: _Linearisation
    cost: jax.Array
    mu: jax.Array  # damping, relative to the scaled curvature
    nu: jax.Array  # Nielsen's growth factor of mu after a rejected step
    it: jax.Array
    status: jax.Array


def _levenberg_marquardt(f, z0, max_iter, tol):
    """Levenberg-Marquardt with Moré's scaling and Nielsen's damping update.

    Each iteration solves ``min |J h + r|^2 + mu |D h|^2`` (D = diag of the column norms),
    tries ``z + h``, and accepts it when the cost falls; the gain ratio ``rho`` (actual over
    predicted decrease) then sets ``mu *= max(1/3, 1 - (2 rho - 1)^3)``; a rejection sets
    ``mu *= nu, nu *= 2`` (Madsen, Nielsen and Tingleff 2004, Algorithm 3.16).
    """
    r0, j0 = _value_and_jacfwd(f, z0)
    cost0 = 0.5 * jnp.sum(r0**2)
    lin0 = _linearise(j0, jnp.zeros_like(z0))
    state = _LMState(
        z0,
        r0,
        j0,
        lin0,
        cost0,
        jnp.asarray(_MU0),
        jnp.asarray(2.0),
        jnp.asarray(0),
        _first_status(cost0, r0, j0, lin0, tol),
    )

    def body(s: _LMState) -> _LMState:
        # Scaled step hs = h * d solves (Js^T Js + mu I) hs = -Js^T r.
        utr = s.lin.u.T @ s.r
        hs = -s.lin.vt.T @ (s.lin.sigma * utr / (s.lin.sigma**2 + s.mu))
        h = hs / s.lin.d
        gs = s.lin.vt.T @ (s.lin.sigma * utr)  # Js^T r
        predicted = 0.5 * hs @ (s.mu * hs - gs)  # L(0) - L(h), > 0 unless h = 0
        z_new = optax.apply_updates(s.z, h)
        r_new, j_new = _value_and_jacfwd(f, z_new)
        cost_new = 0.5 * jnp.sum(r_new**2)
        finite = jnp.isfinite(cost_new) & jnp.all(jnp.isfinite(j_new))
        rho = jnp.where(finite & (predicted > 0.0), (s.cost - cost_new) / predicted, -1.0)
        accept = finite & (rho > 0.0)
        lin_new = _linearise(jnp.where(finite, j_new, s.jac), s.lin.d)

        def pick(new, old):
            return jnp.where(accept, new, old)

        z, r, jac, cost = (
            pick(z_new, s.z),
            pick(r_new, s.r),
            pick(j_new, s.jac),
            pick(cost_new, s.cost),
        )
        lin = jax.tree_util.tree_map(pick, lin_new, s.lin)
        mu = pick(s.mu * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), s.mu * s.nu)
        nu = pick(2.0, 2.0 * s.nu)
        it = s.it + 1
        hnorm = jnp.linalg.norm(h)
        znorm = jnp.linalg.norm(z)
        status = jnp.select(
            [
                accept & (cost == 0.0),
                accept & (_gn_decrement(r, lin) <= tol * cost),
                accept & (hnorm <= tol * (znorm + tol)),
                ~accept & (hnorm <= _EPS * (znorm + _EPS)),
                it >= max_iter,
            ],
            [_PERFECT, _DECREMENT, _STEP, _STALLED, _MAX_ITER],
            _RUNNING,
        )
        return _LMState(z, r, jac, lin, cost, mu, nu, it, status)

    s = jax.lax.while_loop(lambda s: s.status == _RUNNING, body, state)
    return s.z, s.r, s.jac, s.lin, s.it, s.status


def _lbfgs(f, z0, max_iter, tol):
    """optax L-BFGS with the zoom line search on ``0.5 |f(z)|^2``.

    Stops when an iteration lowers the cost by at most ``tol`` relative (or cannot lower it:
    the line search found no better point); convergence is then judged by the same
    Gauss-Newton decrement test as Levenberg-Marquardt, from one Jacobian at the end.
    """

    def cost_fn(z):
        return 0.5 * jnp.sum(f(z) ** 2)

    opt = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(cost_fn)

    def body(carry):
        z, state, _, it, _ = carry
        v, g = value_and_grad(z, state=state)
        updates, state = opt.update(g, state, z, value=v, grad=g, value_fn=cost_fn)
        z_new = optax.apply_updates(z, updates)
        v_new = optax.tree_utils.tree_get(state, "value")
        finite = jnp.isfinite(v_new)
        done = ~finite | (v - v_new <= tol * jnp.abs(v))
        z = jnp.where(finite, z_new, z)
        return z, state, jnp.where(finite, v_new, v), it + 1, done

    def cond(carry):
        _, _, value, it, done = carry
        return ~done & (it < max_iter) & (value > 0.0)

    v0 = cost_fn(z0)
    carry = (z0, opt.init(z0), v0, jnp.asarray(0), ~jnp.isfinite(v0))
    z, _, _, it, _ = jax.lax.while_loop(cond, body, carry)
    r, jac = _value_and_jacfwd(f, z)
    cost = 0.5 * jnp.sum(r**2)
    lin = _linearise(jac, jnp.zeros_like(z))
    status = _first_status(cost, r, jac, lin, tol)
    status = jnp.where(status == _RUNNING, jnp.where(it >= max_iter, _MAX_ITER, _STALLED), status)
    return z, r, jac, lin, it, status


class LogTransform(NamedTuple):
    """Fit positive parameters as ``x = log(value / value0)``, elementwise.

    ``value0`` (shape ``(n,)``, positive, in the parameters' units) is a reference, usually
    the starting guess, so that ``x0 = 0``. A relative change of the value is an absolute
    change of ``x``, so parameters of any units and magnitudes become commensurate, and
    positivity needs no constraint.

    Example::

        tr = LogTransform(jnp.array([60.0, 1e-3]))  # H_km, eps at the start
        fit = least_squares(lambda x: residuals(tr.to_value(x)), jnp.zeros(2))
        H_km, eps = tr.to_value(fit.x)
        H_err, eps_err = tr.value_stderr(fit.x, fit.stderr)
    """

    value0: jax.Array

    def to_x(self, value):
        """Physical values to fit variables: ``log(value / value0)``."""
        return jnp.log(jnp.asarray(value) / self.value0)

    def to_value(self, x):
        """Fit variables to physical values: ``value0 * exp(x)``."""
        return self.value0 * jnp.exp(x)

    def value_stderr(self, x, stderr_x):
        """1-sigma uncertainty of the values by the delta method: ``value * stderr_x``.

        First order in ``stderr_x``: the relative uncertainty of the value is the absolute
        uncertainty of ``x`` (the next term is ``stderr_x**2 / 2`` relative).
        """
        return self.to_value(x) * stderr_x

    def value_covariance(self, x, cov_x):
        """Covariance of the values by the delta method: ``diag(value) cov_x diag(value)``."""
        v = self.to_value(x)
        return v[:, None] * cov_x * v[None, :]


def propagate_covariance(fn: Callable[[jax.Array], jax.Array], x, cov):
    """Delta method: the value and covariance of ``y = fn(x)`` given the covariance of ``x``.

    ``cov_y = G cov G^T`` with ``G = dfn/dx`` (``jax.jacfwd``) at ``x``: first order, so good
    while ``fn`` is close to linear over the uncertainty of ``x``. ``fn`` may return a scalar
    (then ``cov_y`` is its variance) or a vector.

    Args:
        fn: a forward-differentiable function of ``x``.
        x: the point, shape ``(n,)``.
        cov: covariance of ``x``, shape ``(n, n)``, in the units of ``x`` squared.

    Returns:
        ``(y, cov_y)``, ``cov_y`` in the units of ``y`` squared.
    """
    x = jnp.asarray(x, dtype=jnp.float64)
    y, g = _value_and_jacfwd(fn, x)
    g = jnp.reshape(g, (-1, x.shape[0]))
    cov_y = g @ jnp.asarray(cov) @ g.T
    return y, (cov_y[0, 0] if jnp.ndim(y) == 0 else cov_y)


# --------------------------------------------------------------------------- fitting a decay
#
# The model-facing fit: a scenario's model against observed eccentricity and perigee height.

#: Default parameters of :func:`fit`: the scale height and the density level.
DEFAULT_PARAMS = ("atmosphere.H_km", "vehicle.eps")
#: The observed quantities the misfit compares, as named in :class:`Observations`.
OBSERVED = ("e", "hp_km")
#: Per-epoch weightings offered by :func:`fit` (see its docstring).
EPOCH_WEIGHTS = ("span", "equal")
#: Perigee altitude (km) at which a fitted decay counts as a re-entry. Below about 120 km a
#: perigee falls within a day; at 80 km the drag is tens of times the value at 120 km and the
#: vehicle comes down within a revolution or two, so the date hardly depends on the exact value
#: (the fitted Kosmos 482 model goes from 120 km to 80 km in under a day).
REENTRY_ALTITUDE_KM = 80.0
#: Fewest points of the fitted and predicted curves returned for plotting; they have as many
#: as there are observations where that is more (one compiled model then serves the curves
#: and any evaluation at the observation times).
CURVE_POINTS = 200
#: Passes of the per-quantity scale estimate (see :func:`fit`, ``sigma``), and the relative
#: change of the scales at which they stop.
SIGMA_PASSES = 8
#: The same with a density history. A factor in time follows the eccentricity's decay to about
#: the TLE noise, so the scale of e falls from the data's spread to its floor
#: (:data:`DENSITY_SIGMA_FLOOR`), two to four times a pass: on Kosmos 482 from 6e-2 to 2e-5 in
#: 6 to 10 passes. Each pass is warm-started: the passes are a continuation that tightens the
#: fit gradually (started at the floor, Levenberg-Marquardt took 100 iterations from the
#: constant factor and stalled at a higher cost).
DENSITY_SIGMA_PASSES = 16
SIGMA_RTOL = 1e-3
#: Relative step (in the log-transformed parameters) of the central differences that carry
#: the parameter covariance to the re-entry date (error ~ step^2 ~ 1e-8, far below need).
_FD_STEP = 1e-4
#: Knots of a density history per year of the observed span (``density_history=True``): one
#: a year resolves an 11-year solar cycle (a knot every ~1/11 of it) while leaving the decay
#: between sparse observations to the roughness penalty.
DENSITY_KNOTS_PER_YEAR = 1.0
#: The default roughness weight of a density history (``smoothing=None``) makes the penalty
#: a prior whose expected roughness is a solar cycle's: ``ln`` density swinging by
#: +-``SOLAR_CYCLE_LN_AMPLITUDE`` with a period of ``SOLAR_CYCLE_YEARS`` (a factor of 3.3 from
#: minimum to maximum, about the change of the density near 200 km), whose ``integral of
#: s''**2 dt`` is ``A**2 (2 pi / P)**4 / 2`` per year. The penalty ``c^T P c`` of a Gaussian
#: prior of precision ``P`` has expectation ``rank(P) = K - 2``, so
#: ``smoothing = (K - 2) / (span_years * that)``: 50 for 26 knots over 25 years.
SOLAR_CYCLE_LN_AMPLITUDE = 0.6
SOLAR_CYCLE_YEARS = 11.0
#: Lower bounds of the estimated misfit scales in a density-history fit (``e``
#: nondimensional, ``hp_km`` in km): the noise of TLE mean elements, measured as the scatter
#: about a cubic in time over the Kosmos 482 arc of 2002-08-01 to 2002-09-29 (216 sets:
#: 1.7e-5 in e, 0.15 km in perigee height). A density factor in time can follow the
#: eccentricity at a few sparse epochs exactly; estimated from the misfit alone the scale of
#: ``e`` would then fall towards zero and its weight swamp the roughness penalty.
DENSITY_SIGMA_FLOOR = {"e": 2e-5, "hp_km": 0.15}
#: :func:`least_squares` tolerance of a density-history fit. Its eccentricity scale is the
#: TLE noise (:data:`DENSITY_SIGMA_FLOOR`), so the model's own integration error (the adaptive
#: solver's ``averaged_rtol`` 1e-7 on e ~ 0.1-0.3: ~1e-3 of the scale per residual) leaves the
#: cost unresolved far above 1e-10 relative, where Levenberg-Marquardt would stall ("no step
#: lowers the cost"). At 1e-6 the Gauss-Newton step left is at most ``sqrt(1e-6 (m - n))``
#: standard errors, 0.02 for Kosmos 482, and the fit stops by its step test; the knots agree
#: with those of a stalled 1e-10 fit to 1e-3.
DENSITY_TOL = 1e-6
DAYS_PER_YEAR = 365.25
# Stop keys of a scenario, all replaced by the re-entry altitude in a fit.
_STOP_KEYS = ("stop.e", "stop.perigee_altitude_km", "stop.days")


class DecayFit(NamedTuple):
    """Result of :func:`fit`: a model fitted to an observed decay, and its prediction.

    Attributes:
        params: fitted values, by scenario key (``"atmosphere.H_km"`` in km, ``"vehicle.eps"``
            nondimensional, eq. (1.4)).
        stderr: their 1-sigma uncertainties from the Gauss-Newton curvature (delta method
            through the log transform), same keys.
        correlation: correlation matrix of the fitted parameters, ``(n, n)``, order of
            ``params``.
        rms: root-mean-square misfit (model minus observed) of each observed quantity,
            ``{"e": ..., "hp_km": ...}`` (``hp_km`` in km), with the epoch weights of the fit.
        sigma: the per-quantity scales that divided the misfits, ``{"e": ..., "hp_km": ...}``
            (``e`` nondimensional, ``hp_km`` in km).
        iterations: Levenberg-Marquardt iterations, all passes together.
        converged: whether the last pass met its convergence test.
        message: the solver's last message, with any warning about the fit or the prediction.
        wall_s: wall time of the whole :func:`fit` call (compilation included), s.
        predicted_reentry_utc: ISO 8601 date (UTC) at which the fitted model, started from
            the last observation, brings the perigee down to ``reentry_altitude_km``; ``None``
            when the observations carry no absolute epochs or the model does not get there.
        reentry_days: that time, days after the last observation (NaN if none).
        reentry_stderr_days: its 1-sigma uncertainty from the parameter covariance, days.
        model: the model fitted.
        scenario: the fitted scenario (initial orbit from the first observation, the fitted
            values set, stopping at the re-entry altitude).
        observations: the observations fitted.
        curves: arrays for plotting: ``t_days``, ``e``, ``hp_km`` of the fitted trajectory
            from the first to the last observation; ``pred_t_days``, ``pred_e``,
            ``pred_hp_km`` of the prediction from the last observation to re-entry
            (``t_days`` from the first observation); ``fit_e``, ``fit_hp_km``: the model at
            the observation times. ``t_days`` in days, ``hp_km`` in km, ``e`` nondimensional.
        density_history: the fitted density factor in time (:class:`DensityHistory`), or
            ``None`` when not fitted.
    """

    params: dict
    stderr: dict
    correlation: np.ndarray
    rms: dict
    sigma: dict
    iterations: int
    converged: bool
    message: str
    wall_s: float
    predicted_reentry_utc: str | None
    reentry_days: float
    reentry_stderr_days: float
    model: str
    scenario: Any
    observations: Any
    curves: dict
    density_history: DensityHistory | None = None

    def to_dict(self) -> dict:
        """Plain, JSON-serialisable summary (the curves and the observations left out;
        ``density_history`` only when fitted)."""
        obs = self.observations
        epochs = None
        if obs.has_epochs:
            epochs = [np.datetime_as_string(obs.epoch[i], unit="s") + "Z" for i in (0, -1)]
        return {
            "params": dict(self.params),
            "stderr": dict(self.stderr),
            "correlation": np.asarray(self.correlation).tolist(),
            "rms": dict(self.rms),
            "sigma": dict(self.sigma),
            "iterations": self.iterations,
            "converged": self.converged,
            "message": self.message,
            "wall_s": self.wall_s,
            "predicted_reentry_utc": self.predicted_reentry_utc,
            "reentry_days_after_last": _finite_or_none(self.reentry_days),
            "reentry_stderr_days": _finite_or_none(self.reentry_stderr_days),
            "model": self.model,
            "observations": {"source": obs.source, "count": int(obs.t_days.shape[0]),
                             "first_last_utc": epochs},
            "scenario": self.scenario.name,
            **({} if self.density_history is None
               else {"density_history": self.density_history.to_dict()}),
        }


class DensityHistory(NamedTuple):
    """A density factor in time fitted to a decay (:func:`fit` with ``density_history``).

    The factor multiplies the scenario's atmosphere at every height; its ``ln`` is the natural
    cubic spline through ``log_factor`` at the knots, held to mean zero over the knots (the
    mean level is the fitted ``eps``).

    Attributes:
        t_days: knot times, days since the first observation, ``(K,)``.
        dates: knot dates, ISO 8601 UTC (``YYYY-MM-DD``), or ``None`` without absolute epochs.
        log_factor: ``ln`` of the factor at the knots, ``(K,)``.
        log_stderr: its 1-sigma uncertainty (Gauss-Newton, the penalty as a prior), ``(K,)``.
        factor: ``exp(log_factor)``; stderr: its uncertainty, ``factor * log_stderr``.
        smoothing: the roughness weight used (years^3 per unit of cost).
        effective_parameters: ``tr(A^-1 J_d^T J_d)``: how many of the fit's variables the
            data determine (the rest the penalty).
        f107_81d: the 81-day mean F10.7 (sfu) at the knots from the packaged space-weather
            file (``None`` without epochs or outside the file).
        f107_observed: per knot, whether that flux is observed (the file's forecast begins
            after 2023-05-15).
        correlation_f107_81d: Pearson correlation of ``log_factor`` with ``ln F10.7a`` over
            the knots with observed flux (``None`` with fewer than 3 of them).
        slope_vs_log_f107_81d: the least-squares slope of ``log_factor`` on ``ln F10.7a`` over
            the same knots (the factor's effective power of the flux).
        intervals: ``(n, 2)`` start and end (days since the first observation) of the spans
            between observations, each at least half a knot spacing (closer observations
            merged): what the decay determines is the density integrated over each of them.
        interval_log_factor, interval_log_f107_81d: ``ln`` of the mean factor and of the mean
            F10.7a over each interval (``None`` without flux).
        interval_observed: per interval, whether its flux is all observed.
        correlation_f107_81d_intervals: Pearson correlation of the two over the intervals
            whose flux is all observed (``None`` with fewer than 3): unlike the knots', it
            does not depend on how the penalty fills a gap in the observations.
        timing: the fitted model's :class:`TimingResiduals` (days).
    """

    t_days: np.ndarray
    dates: list | None
    log_factor: np.ndarray
    log_stderr: np.ndarray
    factor: np.ndarray
    stderr: np.ndarray
    smoothing: float
    effective_parameters: float
    f107_81d: np.ndarray | None
    f107_observed: np.ndarray | None
    correlation_f107_81d: float | None
    slope_vs_log_f107_81d: float | None
    intervals: np.ndarray | None = None
    interval_log_factor: np.ndarray | None = None
    interval_log_f107_81d: np.ndarray | None = None
    interval_observed: np.ndarray | None = None
    correlation_f107_81d_intervals: float | None = None
    timing: Any = None

    def to_dict(self) -> dict:
        """Plain, JSON-serialisable form (the timing residuals as their rms and max, days)."""

        def floats(a):
            return None if a is None else [float(v) for v in np.asarray(a)]

        tm = self.timing
        return {
            "knots": int(self.t_days.shape[0]),
            "dates": self.dates,
            "t_days": floats(self.t_days),
            "factor": floats(self.factor),
            "stderr": floats(self.stderr),
            "log_factor": floats(self.log_factor),
            "log_stderr": floats(self.log_stderr),
            "smoothing": self.smoothing,
            "effective_parameters": self.effective_parameters,
            "f107_81d": floats(self.f107_81d),
            "f107_observed": None if self.f107_observed is None
            else [bool(v) for v in self.f107_observed],
            "correlation_f107_81d": self.correlation_f107_81d,
            "correlation_basis": "knots with observed F10.7a: ln factor against ln F10.7a",
            "slope_vs_log_f107_81d": self.slope_vs_log_f107_81d,
            "intervals_t_days": None if self.intervals is None
            else [floats(row) for row in self.intervals],
            "interval_log_factor": floats(self.interval_log_factor),
            "interval_log_f107_81d": floats(self.interval_log_f107_81d),
            "interval_observed": None if self.interval_observed is None
            else [bool(v) for v in self.interval_observed],
            "correlation_f107_81d_intervals": self.correlation_f107_81d_intervals,
            "timing_rms_days": None if tm is None else _finite_or_none(tm.rms_days),
            "timing_rms_equal_days": None if tm is None else _finite_or_none(tm.rms_equal_days),
            "timing_max_abs_days": None if tm is None else _finite_or_none(tm.max_abs_days),
        }


def fit(
    observations: Any,
    scenario: Any = None,
    params: Sequence[str] = DEFAULT_PARAMS,
    model: str = "averaged",
    *,
    start: dict | None = None,
    sigma: dict | None = None,
    epoch_weights: str = "span",
    reentry_altitude_km: float = REENTRY_ALTITUDE_KM,
    max_iter: int = 100,
    tol: float | None = None,
    density_history: bool | int = False,
    smoothing: float | None = None,
) -> DecayFit:
    """Fit scenario parameters to an observed decay of eccentricity and perigee height.

    The model (``"averaged"`` by default: the first-approximation averaged system, whose slow
    elements are what SGP4 mean elements in a TLE history also are; ``"laplace"`` is faster
    and valid while ``lambda p`` stays large; ``"exact"`` works but costs a revolution-by-
    revolution integration per evaluation) starts from the first observation (``orbit.e0``
    and ``orbit.hp0_km`` from it) and is sampled at every observation time. The residual is

        r = [ sqrt(w_i) (e_model(t_i) - e_i) / sigma_e,
              sqrt(w_i) (hp_model(t_i) - hp_i) / sigma_hp ],

    minimised by :func:`least_squares` (Levenberg-Marquardt, forward-mode Jacobians through
    the integration and its stop event) over the parameters in log variables
    ``x = log(value / start)`` (:class:`LogTransform`; keys that may be negative, such as
    ``vehicle.cy``, are fitted linearly in units of their start). After the modelled stop (a
    run that re-enters before the last observation) the model is held at its final state, so
    the misfit stays finite and continuous and the solver can climb back.

    Weights:

    - ``sigma`` (per quantity): by default estimated from the fit itself, as the maximum-
      likelihood scale of each quantity's misfit: the fit is repeated (warm-started; the
      solver is not recompiled) with ``sigma_q`` set to the weighted rms misfit of ``q`` until
      the scales settle. For a real satellite the misfit is dominated by what the model
      leaves out (a density that follows the solar cycle, luni-solar and zonal perturbations
      of the perigee), not by the TLE noise (about 3e-5 in ``e`` and 0.2 km in perigee height
      over a dense arc): scales from the noise would let one quantity's systematic misfit
      swamp the other; scales from the misfit give each quantity the weight its agreement
      with the model earns. Give ``{"e": ..., "hp_km": ...}`` to fix them instead (for
      synthetic data, the known noise).
    - ``epoch_weights``: ``"span"`` (default) weights each observation by the time it stands
      for, half the gap to each neighbour (normalised to mean 1), so the misfit approximates
      the time integral of the squared error: a dense arc of a few weeks counts as a few
      weeks, not as hundreds of independent points (a TLE history is seldom evenly sampled,
      and model errors are correlated in time). For evenly spaced observations it equals
      ``"equal"`` but for the two end points, which count half.

    Uncertainties: from the Gauss-Newton curvature ``A = J^T J`` at the solution, as the
    covariance of a weighted least-squares estimate, ``s^2 A^-1 (J^T W J) A^-1`` (``W`` the
    epoch weights; with equal weights this is ``s^2 (J^T J)^-1`` of :class:`FitResult`), the
    variance ``s^2`` estimated from the misfit itself. They assume independent misfits, so
    where the misfit is systematic (a real satellite) they understate the real uncertainty.

    Re-entry: the fitted model is started again from the last observation (its ``e`` and
    perigee height, the fitted parameters, the same ``r1``; a flux history read from the last
    observation on: observed to 2023-05-15, then the forecast made then) and run until the
    perigee falls to ``reentry_altitude_km``; the date's uncertainty is the parameter covariance carried
    through by the delta method (central differences of the compiled model).

    Density history (``density_history``): the scenario's atmosphere is multiplied by a
    smooth factor of time, ``exp(s(t))`` (:class:`~satdrag_jax.atmosphere.FactorHistory`):
    ``s`` the natural cubic spline through K values at knots evenly spaced from the first
    observation to the last (``True``: :data:`DENSITY_KNOTS_PER_YEAR` per year of the span,
    at least 2; an integer: that many), fitted with ``params``. A factor that is the same at
    every height changes the speed of the decay and not its path in (e, perigee), so it is
    determined by the timing of the observations, and ``params`` by the path (``H_km``) and
    the mean level (``eps``): the knot values are held to mean zero (``eps`` carries the
    level; they are fitted as K - 1 coordinates of an orthonormal mean-free basis). The
    roughness penalty ``smoothing * integral of s''(t)**2 dt`` (``t`` in years), added to the
    cost as the rows ``sqrt(smoothing) D2 ln_factor / dt**1.5`` (``D2`` the second
    differences, ``dt`` the knot spacing in years: a Riemann sum of the integral, so the
    weight does not depend on K), stands against the weighted data cost (about 1 per
    observation and quantity at the solution). It is a Gaussian prior on ``s``: the default
    (:func:`default_smoothing`) expects the roughness of a solar cycle, ``ln`` density
    swinging by +-0.6 in 11 years. Where the observations are dense the data decide and the
    weight hardly matters (on Kosmos 482 the fitted curve is the same for 1 and 50 where the
    TLEs are); where they leave a gap, only the decay across it is known, the penalty shapes
    ``s`` (the least-curvature curve that keeps that decay) and the stderr there is the
    prior's. The misfit scales (``sigma``, estimated as above) are not taken below
    :data:`DENSITY_SIGMA_FLOOR`, the TLE noise, and may take up to
    :data:`DENSITY_SIGMA_PASSES` passes. After the last observation the factor is held at
    its end value (for the prediction).
    The report (:class:`DensityHistory`) has the factor at the knots with stderr, the
    correlation of ``ln`` factor with the log of the 81-day mean F10.7 at the knots, and the
    timing residuals (:func:`timing_residuals`).

    Args:
        observations: :class:`~satdrag_jax.observations.Observations` or a path to a TLE or
            CSV file (:func:`~satdrag_jax.observations.load_observations`).
        scenario: a :class:`~satdrag_jax.scenario.Scenario`, a built-in name or a TOML path:
            everything not fitted (``r1``, ``Cx``, the solver) and the start values of the
            fitted keys. Its initial orbit size and eccentricity are replaced by the first
            observation, its stops by the re-entry altitude. ``None``: a scenario with
            ``r1`` at the initial perigee radius (so ``eps = rho_p r_p S / (2 m)`` is the
            initial perigee density level, eq. (1.4)), ``Cx = 1`` (only ``Cx eps`` is
            determined by a decay) and start values from El'iasberg's closed forms fitted to
            the first and last observations (:func:`start_estimate`).
        params: scenario keys to fit (numeric keys of the schema).
        model: ``"averaged"``, ``"laplace"`` or ``"exact"`` (``"analytic"`` has no history).
        start: start values by key, overriding the scenario's.
        sigma: fixed per-quantity scales ``{"e": ..., "hp_km": ...}`` (``e`` nondimensional,
            ``hp_km`` in km); ``None`` estimates them (above).
        epoch_weights: ``"span"`` or ``"equal"`` (above).
        reentry_altitude_km: perigee altitude of re-entry, km (:data:`REENTRY_ALTITUDE_KM`).
        max_iter, tol: of each :func:`least_squares` pass (``tol=None``: 1e-10, or
            :data:`DENSITY_TOL` with a density history).
        density_history: ``False`` (none), ``True`` (the default number of knots) or the
            number of knots K (at least 2): fit a density factor in time (above).
        smoothing: the roughness weight (above), ``>= 0`` (0: no penalty; then knots in a
            gap of the observations are not determined), in years^3 per unit of cost;
            ``None``: :func:`default_smoothing`.

    Returns:
        :class:`DecayFit` (``density_history`` set when fitted).

    Raises:
        ScenarioError: bad keys, model, weights, start values, scales, knots or smoothing;
            too few observations (``2 n_obs <=`` the number of fitted variables); observations
            without a time span for a density history; a ``reentry_altitude_km`` not below
            the lowest observed perigee; a scenario that does not load.
        ObservationError: (a ``ValueError``) for an unreadable observation file.
        RuntimeError: if float64 is not enabled (``jax_enable_x64``).
    """
    from . import models
    from .observations import Observations, load_observations
    from .params import build, split
    from .scenario import ScenarioError

    t_wall = time.perf_counter()
    obs = observations if isinstance(observations, Observations) else load_observations(observations)
    keys = tuple(params)
    if not keys:
        raise ScenarioError("params: give at least one scenario key to fit")
    if len(set(keys)) != len(keys):
        raise ScenarioError(f"params = {','.join(keys)}: a key is repeated")
    if model not in ("averaged", "laplace", "exact"):
        raise ScenarioError(
            f"model = {model!r}: fit needs a time history; use 'averaged', 'laplace' or 'exact'"
        )
    if epoch_weights not in EPOCH_WEIGHTS:
        raise ScenarioError(
            f"epoch_weights = {epoch_weights!r}: must be one of " + ", ".join(EPOCH_WEIGHTS)
        )
    n_obs = obs.t_days.shape[0]
    knots = _density_knots(density_history, obs)
    if tol is None:
        tol = DENSITY_TOL if knots else 1e-10
    if knots and smoothing is None:
        smoothing = default_smoothing(knots, float(obs.t_days[-1]))
    if knots and not (isinstance(smoothing, (int, float, np.floating, np.integer))
                      and not isinstance(smoothing, bool) and 0.0 <= float(smoothing) < np.inf):
        raise ScenarioError(f"smoothing = {smoothing!r}: must be a number >= 0 (finite)")
    n_keys = len(keys)
    n_x = n_keys + max(knots - 1, 0)
    if 2 * n_obs <= n_x:
        extra = f" and {knots} knots" if knots else ""
        raise ScenarioError(
            f"{obs.source}: {n_obs} observation(s) give {2 * n_obs} residuals for "
            f"{len(keys)} parameters{extra}: too few to fit"
        )
    if not (float(reentry_altitude_km) < float(np.min(obs.hp_km))):
        raise ScenarioError(
            f"reentry_altitude_km = {reentry_altitude_km!r}: must be below the lowest observed "
            f"perigee ({float(np.min(obs.hp_km)):.3f} km)"
        )
    sc = fit_scenario(obs, scenario, reentry_altitude_km)
    sc = models._restructure(sc, keys)
    models._check_model(model, sc)
    if "vehicle.eps" in keys and "vehicle.eps" not in sc.values:  # given as its factors
        sc = sc.replace(**{"vehicle.eps": float(build(*reversed(split(sc))).eps)})
    missing = [k for k in keys if k not in sc.values]
    if missing:
        raise ScenarioError(
            f"params: {', '.join(missing)} not set in the scenario (a fit replaces its stops)"
        )
    if start:
        unknown = [k for k in start if k not in keys]
        if unknown:
            raise ScenarioError(f"start: {', '.join(unknown)} not among params {','.join(keys)}")
        sc = sc.replace(**{k: float(v) for k, v in start.items()})
    config, values = split(sc)
    if "vehicle.cn" in keys:
        config = config._replace(lateral=True)
    value0 = np.array([values[k] for k in keys])
    is_log = np.array([_positive_key(k) for k in keys])
    for k, v, lg in zip(keys, value0, is_log):
        if lg and not v > 0.0:
            raise ScenarioError(f"{k} = {v!r}: a fitted {k} must start positive")

    w = _epoch_weights(obs.t_days, epoch_weights)
    fixed_sigma = sigma is not None
    floor = np.array([DENSITY_SIGMA_FLOOR[q] if knots else 0.0 for q in OBSERVED])
    sig = _check_sigma(sigma) if fixed_sigma else _spread(obs, w)
    values_j = {k: jnp.asarray(v) for k, v in values.items()}
    t_hours = jnp.asarray(obs.t_days * 24.0)
    residual = _residual_fn(config, model, keys, knots)
    history_args = ()
    if knots:
        dt_h = float(obs.t_days[-1]) * 24.0 / (knots - 1)
        basis = _mean_free_basis(knots)
        penalty = _roughness_rows(knots, dt_h / (24.0 * DAYS_PER_YEAR), float(smoothing))
        history_args = (jnp.asarray(basis), jnp.asarray(0.0), jnp.asarray(dt_h),
                        jnp.asarray(penalty))

    def solve(x0, s):
        sw = jnp.sqrt(jnp.asarray(w))
        args = (values_j, jnp.asarray(value0), jnp.asarray(is_log), t_hours,
                jnp.asarray(obs.e), jnp.asarray(obs.hp_km), sw / s[0], sw / s[1], *history_args)
        return least_squares(residual, x0, args=args, max_iter=max_iter, tol=tol)

    x = jnp.zeros(n_x)
    iterations = 0
    settled = True  # whether the misfit scales stopped changing (fixed sigma: nothing to settle)
    passes = 1 if fixed_sigma else (DENSITY_SIGMA_PASSES if knots else SIGMA_PASSES)
    for _ in range(passes):
        res = solve(x, sig)
        iterations += res.iterations
        x = res.x
        misfit = _misfit(res.residual[: 2 * n_obs], sig, w, n_obs)
        rms = np.sqrt(np.sum(w[None, :] * misfit**2, axis=1) / np.sum(w))
        if fixed_sigma or not np.all(np.isfinite(rms)) or np.any(rms == 0.0):
            break
        new = np.maximum(rms, floor)
        change = np.max(np.abs(new / sig - 1.0))
        sig = new
        settled = change < SIGMA_RTOL
        if settled:
            break
    message = res.message
    # A pass that ended early (a zero or non-finite misfit) leaves the scales as they are.
    if not settled:
        message += f"; the misfit scales had not settled after {passes} passes"

    xv = np.asarray(x)
    cov_x, n_eff = _weighted_covariance(res, np.tile(w, 2))
    fitted = _to_value(xv[:n_keys], value0, is_log)
    jac_v = np.where(is_log, fitted, np.where(value0 != 0.0, np.abs(value0), 1.0))
    cov_v = jac_v[:, None] * cov_x[:n_keys, :n_keys] * jac_v[None, :]
    err = np.sqrt(np.diag(cov_v))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_v / (err[:, None] * err[None, :])
    fitted_sc = sc.replace(**{k: float(v) for k, v in zip(keys, fitted)})

    # Curves, the re-entry prediction and its uncertainty, from one compiled primal model.
    model_fn = _curve_fn(config, model)
    n_curve = max(CURVE_POINTS, n_obs)
    grid_h = np.linspace(0.0, obs.t_days[-1] * 24.0, n_curve)
    t_last_h = float(obs.t_days[-1]) * 24.0

    def factor(xx, t0_h=0.0):  # the density factor of fit variables xx (knots from t0_h)
        return (basis @ np.asarray(xx)[n_keys:], t0_h, dt_h) if knots else None

    _, _, e_c, hp_c = _call(model_fn, values, keys, fitted, grid_h, factor(xv))
    e_c, hp_c = e_c[:-1], hp_c[:-1]
    fit_e = obs.e + misfit[0]
    fit_hp = obs.hp_km + misfit[1]
    pred_values = dict(values, **{"orbit.e0": float(obs.e[-1]),
                                  "orbit.hp0_km": float(obs.hp_km[-1])})
    if "atmosphere.date_offset_days" in values:  # the activity history at the last observation
        pred_values["atmosphere.date_offset_days"] = (values["atmosphere.date_offset_days"]
                                                      + float(obs.t_days[-1]))
        # atmosphere.reference_offset_days stays the first observation's (fit_scenario): the
        # same law as the fitted run's, eps and the flux corrections referred to that time.
        # Referred to the last observation the density was renormalised there (Kosmos 482,
        # 2025-01-02: by 1 / 0.813 with the former packaged fit) and the prediction early.

    def t_reentry(xx):
        t, status, _, _ = _call(model_fn, pred_values, keys, _to_value(xx[:n_keys], value0, is_log),
                                grid_h, factor(xx, -t_last_h))
        return t if status == _STOPPED_STATUS else np.nan

    t_re_h = t_reentry(xv)
    t_re_err_h = np.nan
    pred = {"pred_t_days": np.array([]), "pred_e": np.array([]), "pred_hp_km": np.array([])}
    if np.isfinite(t_re_h):
        g = np.empty(n_x)
        for j in range(n_x):
            step = np.zeros(n_x)
            step[j] = _FD_STEP
            g[j] = (t_reentry(xv + step) - t_reentry(xv - step)) / (2.0 * _FD_STEP)
        t_re_err_h = float(np.sqrt(g @ cov_x @ g))
        # Samples up to just before the stop, then the stop itself. With other sample points
        # the solver's steps differ and the event root moves by ~ its tolerance, so a sample
        # may fall after the stop of this run: it is NaN and left out.
        pred_h = np.linspace(0.0, t_re_h * (1.0 - 1e-6), n_curve)
        _, _, pe, php = _call(model_fn, pred_values, keys, fitted, pred_h, factor(xv, -t_last_h))
        pred_h = np.append(pred_h, t_re_h)
        keep = np.isfinite(pe)
        pred_h, pe, php = pred_h[keep], pe[keep], php[keep]
        pred = {"pred_t_days": obs.t_days[-1] + pred_h / 24.0, "pred_e": pe, "pred_hp_km": php}
    else:
        message += (f"; no re-entry prediction: from the last observation the fitted model "
                    f"does not bring the perigee down to {reentry_altitude_km:g} km")
    if not np.all(np.isfinite(e_c)):
        message += ("; the fitted trajectory ends before the last observation (re-entry or "
                    "step limit): the late observations are compared with its final state")
    reentry_utc = None
    if obs.has_epochs and np.isfinite(t_re_h):
        when = obs.epoch[-1] + np.timedelta64(round(t_re_h * 3.6e9), "us")
        reentry_utc = str(np.datetime_as_string(when, unit="D"))
    curves = {"t_days": grid_h / 24.0, "e": e_c, "hp_km": hp_c, "fit_e": fit_e,
              "fit_hp_km": fit_hp, **pred}
    history = None
    if knots:
        history = _density_report(obs, xv[n_keys:], cov_x[n_keys:, n_keys:], basis, dt_h,
                                  float(smoothing), n_eff)
        timing = timing_residuals(fitted_sc, obs, model, epoch_weights=epoch_weights,
                                  density_history=history)
        history = history._replace(timing=timing)
    return DecayFit(
        params={k: float(v) for k, v in zip(keys, fitted)},
        stderr={k: float(v) for k, v in zip(keys, err)},
        correlation=corr,
        rms={q: float(v) for q, v in zip(OBSERVED, rms)},
        sigma={q: float(v) for q, v in zip(OBSERVED, sig)},
        iterations=iterations,
        converged=bool(res.converged),
        message=message,
        wall_s=time.perf_counter() - t_wall,
        predicted_reentry_utc=reentry_utc,
        reentry_days=float(t_re_h / 24.0),
        reentry_stderr_days=float(t_re_err_h / 24.0),
        model=model,
        scenario=fitted_sc,
        observations=obs,
        curves=curves,
        density_history=history,
    )


class TimingResiduals(NamedTuple):
    """How far in time a fitted decay runs from the observed one (:func:`timing_residuals`).

    Attributes:
        days: per observation, the time at which the fitted model's ``e`` falls to the
            observed ``e``, minus the observation's time, days (positive: the model is late);
            NaN where the model never takes that ``e`` (it stops first).
        rms_days: their root mean square with the fit's epoch weights (``"span"``: each
            observation weighted by the time it stands for, so the rms approximates the time
            average over the observed span), days; NaN if any is NaN.
        rms_equal_days: the same with equal weights (here dominated by any dense arc), days.
        max_abs_days: the largest ``|days|``.
        weights: the epoch weights used for ``rms_days`` (mean 1).
    """

    days: np.ndarray
    rms_days: float
    rms_equal_days: float
    max_abs_days: float
    weights: np.ndarray


def timing_residuals(scenario: Any, observations: Any, model: str = "averaged", *,
                     points: int | None = None, epoch_weights: str = "span",
                     density_history: DensityHistory | None = None) -> TimingResiduals:
    """The timing residuals of a decay: model time at each observed ``e`` minus its time.

    A misfit in ``e`` at a fixed time depends on how fast ``e`` falls there; the misfit in
    time at a fixed ``e`` does not: it says how many days early or late the fitted model
    passes each observed state. The eccentricity is used because it falls monotonically
    under drag alone and is what the decay is made of (the perigee height also moves with the
    luni-solar and zonal perturbations the model leaves out).

    The model (``scenario``, started at the first observation and run to its stop: for a
    fit, ``DecayFit.scenario``) is sampled at ``points`` times evenly spaced over its whole run
    (by default ``max(CURVE_POINTS, n_obs)``, so a fit's compiled curve function serves), plus
    the end, and the time at which ``e`` falls to each observed value is read by linear
    interpolation in ``e`` (``e`` falls monotonically in a ballistic decay). On Kosmos 482
    (230 points over the 29-year run) the interpolation moves the rms by at most 0.13 day
    and each residual by at most 0.5 day against 2000 points (measured, msis fits).

    Args:
        scenario: a :class:`~satdrag_jax.scenario.Scenario` (or name, path) whose initial
            orbit is the first observation's (see :func:`fit_scenario`).
        observations: the :class:`~satdrag_jax.observations.Observations`.
        model: ``"averaged"``, ``"laplace"`` or ``"exact"``.
        points: samples of the model's run.
        epoch_weights: weights of ``rms_days``, ``"span"`` or ``"equal"`` (see :func:`fit`).
        density_history: a fitted density factor in time (``DecayFit.density_history``) that
            multiplies the scenario's atmosphere, or ``None``.

    Returns:
        :class:`TimingResiduals` (days).

    Raises:
        ScenarioError: a scenario that does not load, a model without a time history, or bad
            ``epoch_weights``.
    """
    from . import models
    from .params import split
    from .scenario import ScenarioError, load_scenario

    obs = observations
    sc = load_scenario(scenario)
    if model not in ("averaged", "laplace", "exact"):
        raise ScenarioError(f"model = {model!r}: timing residuals need a time history; use "
                            "'averaged', 'laplace' or 'exact'")
    if epoch_weights not in EPOCH_WEIGHTS:
        raise ScenarioError(
            f"epoch_weights = {epoch_weights!r}: must be one of " + ", ".join(EPOCH_WEIGHTS))
    models._check_model(model, sc)
    config, values = split(sc)
    model_fn = _curve_fn(config, model)
    n = int(points) if points is not None else max(CURVE_POINTS, obs.t_days.shape[0])
    factor = None
    if density_history is not None:
        kt = np.asarray(density_history.t_days) * 24.0
        factor = (density_history.log_factor, kt[0], kt[1] - kt[0])
    t_end, _, _, _ = _call(model_fn, values, (), [], np.linspace(0.0, 1.0, n), factor)
    grid_h = np.linspace(0.0, t_end * (1.0 - 1e-9), n)
    _, _, e, _ = _call(model_fn, values, (), [], grid_h, factor)
    t = np.append(grid_h, t_end) / 24.0
    ok = np.isfinite(e)
    t, e = t[ok], e[ok]
    # e falls with time: interpolate t against e (increasing when reversed).
    model_t = np.interp(obs.e, e[::-1], t[::-1], left=np.nan, right=np.nan)
    days = model_t - obs.t_days
    w = _epoch_weights(obs.t_days, epoch_weights)
    with np.errstate(invalid="ignore"):
        rms = float(np.sqrt(np.sum(w * days**2) / np.sum(w)))
        rms_equal = float(np.sqrt(np.mean(days**2)))
    return TimingResiduals(days, rms, rms_equal, float(np.max(np.abs(days))), w)


def fit_scenario(obs: Any, scenario: Any = None,
                 reentry_altitude_km: float = REENTRY_ALTITUDE_KM) -> Any:
    """The scenario a fit integrates: the initial orbit from the first observation.

    ``orbit.e0`` and ``orbit.hp0_km`` come from the first observation; every stop is replaced
    by ``stop.perigee_altitude_km = reentry_altitude_km``. With the msis flux history
    (``atmosphere.activity = "history"``) the history starts at the first observation's
    epoch: ``atmosphere.date`` its day, ``atmosphere.date_offset_days`` the time of day. With ``scenario=None``: ``r1`` at
    the initial perigee radius, ``Cx = 1`` and the start values of :func:`start_estimate`.

    Args:
        obs: the :class:`~satdrag_jax.observations.Observations`.
        scenario: a :class:`~satdrag_jax.scenario.Scenario`, a built-in name, a TOML path or
            ``None``.
        reentry_altitude_km: the stop, perigee altitude above ``R_E``, km.

    Returns:
        A :class:`~satdrag_jax.scenario.Scenario`.

    Raises:
        ScenarioError: if the scenario does not load or the observed start is inadmissible.
    """
    from .constants import R_E_KM
    from .scenario import _build, _nested, history_activity, load_scenario

    e0, hp0 = float(obs.e[0]), float(obs.hp_km[0])
    if scenario is None:
        r1 = R_E_KM + hp0
        est = start_estimate(obs, r1_km=r1)
        data = {
            "orbit": {"e0": e0, "hp0_km": hp0},
            "atmosphere": {"model": "exponential", "r1_km": r1, "H_km": est["atmosphere.H_km"]},
            "vehicle": {"eps": est["vehicle.eps"], "cx": 1.0},
            "stop": {"perigee_altitude_km": float(reentry_altitude_km)},
        }
        return _build("fit", data, {})
    sc = load_scenario(scenario)
    data = _nested({k: v for k, v in sc.values.items() if k not in _STOP_KEYS})
    data["stop"] = {"perigee_altitude_km": float(reentry_altitude_km)}
    overrides = {"orbit.e0": e0, "orbit.hp0_km": hp0}
    if history_activity(sc.values):
        # The flux history starts at the first observation (relative times: where the
        # scenario says); the offset is always set, so the prediction can move the start.
        if obs.has_epochs:
            day = obs.epoch[0].astype("datetime64[D]")
            overrides["atmosphere.date"] = str(day)
            overrides["atmosphere.date_offset_days"] = float(
                (obs.epoch[0] - day) / np.timedelta64(86400, "s"))
        else:
            overrides["atmosphere.date_offset_days"] = float(
                sc.get("atmosphere.date_offset_days", 0.0))
        # The density is normalised at the start, and stays so in the prediction from the
        # last observation, which moves only the start.
        overrides["atmosphere.reference_offset_days"] = overrides["atmosphere.date_offset_days"]
    return _build(sc.name, data, overrides)


def start_estimate(obs: Any, r1_km: float, cx: float = 1.0) -> dict:
    """Start values of ``H_km`` and ``eps`` from El'iasberg's closed forms, first order.

    ``H`` from the perigee drop between the first and the last observation, (1.23) to first
    order (``rp - rp0 = (h/2) ln[e (1 + e0) / (e0 (1 + e))]``); ``eps`` from the time between
    them, El'iasberg's lifetime formula ((1.26) to first order), with ``r1 = r1_km``. Where
    the observations do not show a falling perigee and eccentricity (a short arc), ``H = 40``
    km, typical near 200 km, and ``eps = 1e-6``. ``H`` is clipped to 5-200 km.

    Args:
        obs: the :class:`~satdrag_jax.observations.Observations`.
        r1_km: the drag radius (geocentric), km.
        cx: drag coefficient (only ``eps Cx`` is determined by a decay).

    Returns:
        ``{"atmosphere.H_km": H in km, "vehicle.eps": eps}`` (``eps`` nondimensional, eq. (1.4),
        at that ``r1``).
    """
    from . import analytic
    from .constants import R_E_KM, hours_to_tau

    e0, e1 = float(obs.e[0]), float(obs.e[-1])
    rp0 = (R_E_KM + float(obs.hp_km[0])) / r1_km
    drop = (float(obs.hp_km[-1]) - float(obs.hp_km[0])) / r1_km
    per_h = float(analytic.perigee_radius(e1, e0, rp0, 1.0, first_order=True)) - rp0
    h = drop / per_h if (e1 < e0 and drop < 0.0 and per_h < 0.0) else 40.0 / r1_km
    h = float(np.clip(h, 5.0 / r1_km, 200.0 / r1_km))
    tau = float(hours_to_tau(24.0 * float(obs.t_days[-1]), r1_km))
    if not (e1 < e0 and tau > 0.0):
        return {"atmosphere.H_km": h * r1_km, "vehicle.eps": 1e-6}
    rho0 = float(np.exp((1.0 - rp0) / h))
    tau1 = float(analytic.duration(e1, e0, rp0, rho0, h, 1.0, cx, first_order=True))
    return {"atmosphere.H_km": h * r1_km, "vehicle.eps": tau1 / tau}


def _positive_key(key: str) -> bool:
    """Whether the schema forbids negative values of ``key`` (then it is fitted in logs)."""
    from .scenario import SCHEMA

    section, _, name = key.partition(".")
    field = SCHEMA.get(section, {}).get(name)
    return field is not None and field.check is not None and field.check(-1.0) is not None


def _to_value(x, value0, is_log):
    """Fit variables to values: ``value0 exp(x)`` (log keys) or ``value0 + |value0| x``."""
    span = jnp.where(value0 != 0.0, jnp.abs(value0), 1.0)
    return jnp.where(is_log, value0 * jnp.exp(x), value0 + span * x)


def default_smoothing(knots: int, span_days: float) -> float:
    """The default roughness weight of a density history: a prior of a solar cycle's roughness.

    ``(knots - 2) / (span_years * A**2 (2 pi / P)**4 / 2)`` with ``A =``
    :data:`SOLAR_CYCLE_LN_AMPLITUDE`, ``P =`` :data:`SOLAR_CYCLE_YEARS` (see there).

    Args:
        knots: the number of knots K (>= 2).
        span_days: the span of the knots, days (> 0).

    Returns:
        ``smoothing`` in years^3 per unit of cost (0 for two knots: no penalty rows).
    """
    per_year = 0.5 * SOLAR_CYCLE_LN_AMPLITUDE**2 * (2.0 * np.pi / SOLAR_CYCLE_YEARS) ** 4
    return max(knots - 2, 0) / (span_days / DAYS_PER_YEAR * per_year)


def _density_knots(density_history, obs) -> int:
    """The number of knots K of a density history (0: none), validated."""
    from .scenario import ScenarioError

    if density_history is None or density_history is False:
        return 0
    span = float(obs.t_days[-1])
    if not span > 0.0:
        raise ScenarioError(f"{obs.source}: density_history needs observations spanning a "
                            "time; all are at one epoch")
    if density_history is True:
        return max(2, round(span / DAYS_PER_YEAR * DENSITY_KNOTS_PER_YEAR) + 1)
    if not isinstance(density_history, (int, np.integer)) or density_history < 2:
        raise ScenarioError(f"density_history = {density_history!r}: give True or a number of "
                            "knots, a whole number >= 2")
    return int(density_history)


def _mean_free_basis(k: int) -> np.ndarray:
    """``(k, k - 1)`` orthonormal columns orthogonal to the ones (Helmert's contrasts)."""
    out = np.zeros((k, k - 1))
    for j in range(1, k):
        out[:j, j - 1] = 1.0
        out[j, j - 1] = -float(j)
        out[:, j - 1] /= np.sqrt(j * (j + 1.0))
    return out


def _roughness_rows(k: int, dt_years: float, smoothing: float) -> np.ndarray:
    """``(k - 2, k)`` rows ``R`` with ``|R c|^2 = smoothing * sum dt (D2 c / dt^2)^2``.

    The Riemann sum of ``smoothing * integral of s''(t)^2 dt`` for knot values ``c`` spaced
    ``dt`` years (``s''`` by second differences), so it does not depend on ``k``.
    """
    rows = np.zeros((max(k - 2, 0), k))
    for i in range(k - 2):
        rows[i, i:i + 3] = (1.0, -2.0, 1.0)
    return rows * (np.sqrt(smoothing) * dt_years**-1.5)


def _f107_81d(obs, t_days):
    """The 81-day mean F10.7 (sfu) at ``t_days`` after the first epoch, and whether observed.

    From :func:`satdrag_jax.atmosphere.flux_history` (linear between day centres); ``(None,
    None)`` without absolute epochs or where the file does not reach.
    """
    from .atmosphere import _space_weather, flux_history

    if not obs.has_epochs:
        return None, None
    day0 = obs.epoch[0].astype("datetime64[D]")
    offset = float((obs.epoch[0] - day0) / np.timedelta64(86400, "s"))
    try:
        flux = flux_history(str(day0))
    except ValueError:
        return None, None
    x = offset + np.asarray(t_days) - 0.5  # day j's value holds at its centre, j + 0.5
    if x[-1] > flux.shape[0] - 1:
        return None, None
    dates, rows = _space_weather()
    last_obs = max(d for d, r in zip(dates, rows) if r["type"] == "OBS")
    when = obs.epoch[0] + (np.asarray(t_days) * 86400e6).astype("timedelta64[us]")
    observed = when < np.datetime64(last_obs) + np.timedelta64(1, "D")
    return np.interp(x, np.arange(flux.shape[0]), flux), observed


def _density_report(obs, z, cov_z, basis, dt_h, smoothing, n_eff) -> DensityHistory:
    """The :class:`DensityHistory` of fitted coordinates ``z`` (covariance ``cov_z``)."""
    k = basis.shape[0]
    c = basis @ z
    err = np.sqrt(np.maximum(np.diag(basis @ cov_z @ basis.T), 0.0))
    t = np.arange(k) * dt_h / 24.0
    t[-1] = float(obs.t_days[-1])
    dates = None
    if obs.has_epochs:
        when = obs.epoch[0] + (t * 86400e6).astype("timedelta64[us]")
        dates = [str(np.datetime_as_string(d, unit="D")) for d in when]
    flux, observed = _f107_81d(obs, t)
    corr = slope = None
    if flux is not None and int(np.sum(observed)) >= 3:
        u, y = np.log(flux[observed]), c[observed]
        if np.std(u) > 0.0 and np.std(y) > 0.0:
            corr = float(np.corrcoef(u, y)[0, 1])
            slope = float(np.polyfit(u, y, 1)[0])
    return DensityHistory(t, dates, c, err, np.exp(c), np.exp(c) * err, smoothing, n_eff, flux,
                          observed, corr, slope, *_interval_means(obs, c, dt_h / 24.0))


def _interval_means(obs, c, dt_days):
    """Spans between observations (at least ``dt_days / 2``), the factor's and F10.7a's ``ln``
    mean over each (daily), whether each span's flux is observed, and the Pearson correlation
    over those that are."""
    import itertools

    from .atmosphere import FactorHistory

    last = float(obs.t_days[-1])
    ends = [0.0]
    for t in obs.t_days[1:]:
        if t - ends[-1] >= 0.5 * dt_days:
            ends.append(float(t))
    if ends[-1] != last:  # a short last span joins the one before
        ends[-1:] = [last] if len(ends) > 1 else [0.0, last]
    intervals = np.array(list(itertools.pairwise(ends)))
    step = min(1.0, dt_days / 10.0)  # days, or finer for short knot spacings
    days = np.arange(0.0, last, step) + 0.5 * step
    law = FactorHistory(None, jnp.asarray(c), 0.0, dt_days)
    factor = np.exp(np.asarray(jax.vmap(law.log_factor)(jnp.asarray(days))))
    ln_f = np.array([np.log(np.mean(factor[(days >= a) & (days < b)])) for a, b in intervals])
    flux, observed = _f107_81d(obs, days)
    if flux is None:
        return intervals, ln_f, None, None, None
    inside = [(days >= a) & (days < b) for a, b in intervals]
    ln_flux = np.array([np.log(np.mean(flux[m])) for m in inside])
    ok = np.array([bool(np.all(observed[m])) for m in inside])
    corr = None
    if int(np.sum(ok)) >= 3 and np.std(ln_f[ok]) > 0.0 and np.std(ln_flux[ok]) > 0.0:
        corr = float(np.corrcoef(ln_f[ok], ln_flux[ok])[0, 1])
    return intervals, ln_f, ln_flux, ok, corr


def _epoch_weights(t_days: np.ndarray, how: str) -> np.ndarray:
    """Per-epoch weights, mean 1: equal, or the time each observation stands for."""
    n = t_days.shape[0]
    if how == "equal" or n < 2 or t_days[-1] <= 0.0:
        return np.ones(n)
    gaps = np.diff(t_days)
    span = 0.5 * (np.concatenate([[0.0], gaps]) + np.concatenate([gaps, [0.0]]))
    return span * (n / np.sum(span))


def _spread(obs: Any, w: np.ndarray) -> np.ndarray:
    """First-pass scales: each quantity's weighted standard deviation about its mean."""
    out = []
    for q in OBSERVED:
        v = getattr(obs, q)
        mean = np.sum(w * v) / np.sum(w)
        s = float(np.sqrt(np.sum(w * (v - mean) ** 2) / np.sum(w)))
        out.append(s if s > 0.0 else (1e-4 if q == "e" else 1.0))
    return np.array(out)


def _check_sigma(sigma: dict) -> np.ndarray:
    from .scenario import ScenarioError

    if set(sigma) != set(OBSERVED):
        raise ScenarioError(f"sigma = {sigma!r}: give both {OBSERVED[0]!r} and {OBSERVED[1]!r}")
    out = np.array([float(sigma[q]) for q in OBSERVED])
    if not np.all(out > 0.0) or not np.all(np.isfinite(out)):
        raise ScenarioError(f"sigma = {sigma!r}: scales must be positive and finite")
    return out


def _weighted_covariance(res: FitResult, w: np.ndarray) -> tuple[np.ndarray, float]:
    """Covariance of the fit variables for residuals ``r_i = sqrt(w_i) u_i / sigma``.

    With independent misfits ``u_i`` of one variance per quantity, the estimate of a
    weighted fit has the sandwich covariance ``s^2 A^-1 B A^-1``: ``A = J^T J`` the
    Gauss-Newton curvature, ``B = J^T diag(w) J``, ``s^2 = sum(r_i^2 / w_i) / (m - n)`` the
    variance of ``u / sigma``. Equal weights give ``B = A`` and the least-squares covariance
    ``s^2 A^-1`` itself. ``A^-1`` is taken from :func:`least_squares` (its SVD).

    Residual rows beyond ``len(w)`` are a penalty (the density history's roughness, ``J_p``):
    it is treated as a Gaussian prior, so it enters ``A`` and ``B`` as ``J_p^T J_p`` (with
    equal weights the covariance is the posterior ``s^2 A^-1``, which includes the
    uncertainty that the smoothing itself leaves, Wahba 1983), and ``n`` in ``s^2`` is the
    effective number of parameters ``tr(A^-1 J_d^T J_d)`` of the data rows ``J_d``.

    Returns:
        ``(covariance, effective number of parameters)``.
    """
    r = np.asarray(res.residual)
    jac = np.asarray(res.jacobian)
    m, n = jac.shape
    md = w.shape[0]
    cov_ls = np.asarray(res.covariance)
    s2_ls = float(np.sum(r**2)) / (m - n)
    a_inv = cov_ls / s2_ls
    jd, jp = jac[:md], jac[md:]
    n_eff = float(np.trace(a_inv @ (jd.T @ jd))) if m > md else float(n)
    s2 = float(np.sum(r[:md] ** 2 / w)) / (md - n_eff)
    b = jd.T @ (w[:, None] * jd) + jp.T @ jp
    return s2 * a_inv @ b @ a_inv, n_eff


def _misfit(r, sig, w, n):
    """``(2, n)`` model minus observed, undone from the weighted residual."""
    r = np.asarray(r).reshape(2, n)
    sw = np.sqrt(w)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(sw > 0.0, r * sig[:, None] / np.where(sw > 0.0, sw, 1.0), np.nan)


def _model_at(values, config, model, t_hours, factor=None):
    """A :class:`~satdrag_jax.models.Result` with ``e``, ``hp_km`` sampled at ``t_hours``.

    Traced in every value and in the times (unlike :func:`satdrag_jax.models.as_function`,
    which bakes them in), so one compilation serves every data set of the same length and
    every start; differentiated in forward mode directly (the stop event by the implicit-
    function theorem, inside the integrator). ``factor``: ``None``, or a density factor in
    time ``(ln_factor (K,), t0_hours, dt_hours)`` multiplying the scenario's atmosphere
    (:class:`~satdrag_jax.atmosphere.FactorHistory`, knots ``t0 + k dt`` in hours from the
    start of the run).
    """
    from . import models
    from .atmosphere import FactorHistory
    from .constants import hours_to_tau
    from .params import build

    prm = build(values, config)
    r1 = values["atmosphere.r1_km"]
    if factor is not None:
        ln_factor, t0_h, dt_h = factor
        prm = prm._replace(atmosphere=FactorHistory(prm.atmosphere, ln_factor, hours_to_tau(t0_h, r1),
                                                    hours_to_tau(dt_h, r1)))
    if model == "exact":
        out = models._solve_built(prm, config, model, config.max_revolutions)
        return out._replace(history=models._interpolate_history(out.history, t_hours))
    return models._solve_built(prm, config, model, 0, hours_to_tau(t_hours, r1))


def _observed(out):
    """Model ``e`` and ``hp_km`` at the sample times; after the stop, the final state."""
    h = out.history
    return (jnp.where(jnp.isnan(h["e"]), out.e, h["e"]),
            jnp.where(jnp.isnan(h["hp_km"]), out.hp_km, h["hp_km"]))


@functools.lru_cache(maxsize=16)
def _residual_fn(config, model: str, keys: tuple[str, ...], knots: int = 0) -> Callable:
    """The weighted residual of :func:`fit`, one function object per static configuration
    (so :func:`least_squares` compiles it once per configuration and data length).

    ``residual(x, values, value0, is_log, t_hours, e_obs, hp_obs, we, wh)``; with a density
    history (``knots`` K > 0) also ``basis, t0_hours, dt_hours, penalty``: ``x`` is then the
    ``keys``' variables followed by K - 1 coordinates ``z`` of the knot values
    ``ln_factor = basis @ z`` (``basis`` (K, K - 1), orthonormal, of mean zero), and the
    residual ends with the K - 2 penalty rows ``penalty @ ln_factor``. Its derivative
    is taken in ``x`` only (the data are never differentiated): a ``custom_jvp`` whose rule is
    one jitted value-and-Jacobian, so the Levenberg-Marquardt solver, which linearises at two
    places (the start and each trial step), traces the model's forward-mode derivative once
    rather than twice. Tracing, not running, is what a fit of the averaged model spends most
    of its first second-minutes on; with the persistent compilation cache it is all that is
    left.
    """

    n_keys = len(keys)

    def raw(x, values, value0, is_log, t_hours, e_obs, hp_obs, we, wh, *history):
        vals = dict(values)
        fitted = _to_value(x[:n_keys], value0, is_log)
        for j, k in enumerate(keys):
            vals[k] = fitted[j]
        factor, rows = None, []
        if knots:
            basis, t0_h, dt_h, penalty = history
            ln_factor = basis @ x[n_keys:]
            factor, rows = (ln_factor, t0_h, dt_h), [penalty @ ln_factor]
        e_m, hp_m = _observed(_model_at(vals, config, model, t_hours, factor))
        return jnp.concatenate([we * (e_m - e_obs), wh * (hp_m - hp_obs), *rows])

    @jax.jit
    def value_and_jac(x, *data):
        return _value_and_jacfwd(lambda z: raw(z, *data), x)

    @jax.custom_jvp
    def residual(x, *data):
        return value_and_jac(x, *data)[0]  # one trace serves this and the rule below

    @residual.defjvp
    def residual_jvp(primals, tangents):
        x, *data = primals
        r, jac = value_and_jac(x, *data)
        return r, jac @ tangents[0]

    return residual


@functools.lru_cache(maxsize=16)
def _curve_fn(config, model: str) -> Callable:
    """Jitted ``(values, t_hours, factor=None) -> (t_end_hours, status, e, hp_km)``: the
    primal model, ``e`` and ``hp_km`` at ``t_hours`` followed by their values at the end of
    the run (``factor``: a density factor in time, as for :func:`_model_at`)."""

    def run(values, t_hours, factor=None):
        out = _model_at(values, config, model, t_hours, factor)
        e = jnp.append(out.history["e"], out.e)
        hp = jnp.append(out.history["hp_km"], out.hp_km)
        return out.t_hours, out.status, e, hp

    return jax.jit(run)


def _call(fn, values, keys, fitted, t_hours, factor=None):
    vals = {k: jnp.asarray(v) for k, v in values.items()}
    for k, v in zip(keys, np.asarray(fitted)):
        vals[k] = jnp.asarray(v)
    if factor is not None:
        factor = tuple(jnp.asarray(v, dtype=jnp.float64) for v in factor)
    t, status, e, hp = fn(vals, jnp.asarray(t_hours), factor)
    return float(t), int(status), np.asarray(e), np.asarray(hp)  # samples, then the end


_STOPPED_STATUS = 0  # satdrag_jax.propagate.STOPPED


def _finite_or_none(v):
    return float(v) if np.isfinite(v) else None


def plot_fit(result: DecayFit, path: str) -> None:
    """Observed against fitted decay: eccentricity and perigee height against time (PNG).

    Needs matplotlib (imported here, with the non-interactive Agg backend). Observations as
    points, the fitted trajectory as a line, the prediction from the last observation to
    re-entry dashed. Time axis in UTC (or days from the first observation), perigee height in
    km. With a density history a third panel shows the fitted factor (the spline, and its
    knots with 1-sigma bars) beside the 81-day mean F10.7 (right axis; the file's forecast
    dashed).

    Args:
        result: a :class:`DecayFit`.
        path: output PNG file.

    Raises:
        ImportError: if matplotlib is not installed (the ``plot`` extra).
    """
    from matplotlib.figure import Figure  # not pyplot: leaves the caller's backend alone

    obs, c = result.observations, result.curves
    if obs.has_epochs:
        t0 = obs.epoch[0]

        def axis(days):
            return t0 + (np.asarray(days) * 86400e6).astype("timedelta64[us]")
    else:

        def axis(days):
            return np.asarray(days)

    dh = result.density_history
    fig = Figure(figsize=(8.0, 6.5 if dh is None else 9.0))
    axes = fig.subplots(2 if dh is None else 3, 1, sharex=True)
    for ax, q, label in ((axes[0], "e", "eccentricity"), (axes[1], "hp_km", "perigee height, km")):
        ax.plot(axis(obs.t_days), getattr(obs, q), ".", ms=4, color="k", label="observed")
        ax.plot(axis(c["t_days"]), c[q], "-", color="C0", label=f"fitted ({result.model})")
        if c["pred_t_days"].size:
            ax.plot(axis(c["pred_t_days"]), c[f"pred_{q}"], "--", color="C3",
                    label="prediction")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    text = ", ".join(f"{k.split('.')[-1]} = {v:.4g} ± {result.stderr[k]:.2g}"
                     for k, v in result.params.items())
    title = f"{obs.source}: {text}"
    if result.predicted_reentry_utc:
        title += f"\nre-entry (perigee {result.scenario['stop.perigee_altitude_km']:g} km) "
        title += f"{result.predicted_reentry_utc} ± {result.reentry_stderr_days:.0f} d"
    axes[0].set_title(title, fontsize=9)
    axes[0].legend(fontsize=8)
    if dh is not None:
        _plot_density_history(axes[2], dh, obs, axis)
    axes[-1].set_xlabel("UTC" if obs.has_epochs else "days since the first observation")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _plot_density_history(ax, dh: DensityHistory, obs, axis) -> None:
    """The density factor over time, with the 81-day mean F10.7 on a second axis."""
    from .atmosphere import FactorHistory

    t = np.linspace(dh.t_days[0], dh.t_days[-1], 1200)
    law = FactorHistory(None, jnp.asarray(dh.log_factor), dh.t_days[0], dh.t_days[1] - dh.t_days[0])
    ax.plot(axis(t), np.exp(np.asarray(law.log_factor(jnp.asarray(t)))), "-", color="C2",
            label="density factor (fitted)")
    ax.errorbar(axis(dh.t_days), dh.factor, yerr=dh.stderr, fmt="o", ms=3, color="C2",
                capsize=2, lw=0.8, label="knots, ±1σ")
    ax.axhline(1.0, color="C2", lw=0.5, alpha=0.5)
    ax.set_ylabel("density factor", color="C2")
    ax.grid(alpha=0.3)
    ax.plot(axis(obs.t_days), np.full(obs.t_days.shape, 0.03), "|", ms=8, color="k",
            transform=ax.get_xaxis_transform(), label="TLE epochs")
    text = f"density history: {dh.t_days.shape[0]} knots, smoothing {dh.smoothing:.3g}"
    if dh.correlation_f107_81d is not None:
        text += (f"\ncorrelation of ln factor with ln F10.7a (observed flux): "
                 f"{dh.correlation_f107_81d:+.3f} at the knots")
    if dh.correlation_f107_81d_intervals is not None:
        text += (f", {dh.correlation_f107_81d_intervals:+.3f} over the "
                 f"{int(np.sum(dh.interval_observed))} spans between TLEs")
    ax.set_title(text, fontsize=9)
    handles, labels = ax.get_legend_handles_labels()
    flux, observed = _f107_81d(obs, t)
    if flux is not None:
        twin = ax.twinx()
        for mask, style, label in ((observed, "-", "81-day mean F10.7"),
                                   (~observed, "--", "81-day mean F10.7 (forecast)")):
            if np.any(mask):
                twin.plot(axis(t[mask]), flux[mask], style, color="C1", lw=1.0, label=label)
        twin.set_ylabel("F10.7a, sfu", color="C1")
        h2, l2 = twin.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    ax.legend(handles, labels, fontsize=8, loc="upper center", ncol=2)
