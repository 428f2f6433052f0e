"""The thermosphere from many decays: one density correction fitted to a population of objects.

Every object's decay is drag times density. [`estimate_density`][satdrag_jax.estimation.density_estimate.estimate_density] fits, jointly and by
Gauss-Newton, every object's ballistic coefficient ``B`` and initial mean semi-major axis,
and one correction to NRLMSIS's density shared by all of them,

    ln rho(t, h) = ln rho_NRLMSIS(t, h) + d(t, h),

``d`` on daily nodes and a few height nodes ([`DensityCorrection`][satdrag_jax.atmosphere.correction.DensityCorrection]), with a Gaussian
prior on it (module constants) and its time-mean at each height held at zero (that level is
degenerate with the ``B``s). The objects' decays run vmapped in one jitted program: the
averaged equations under NRLMSIS fed its daily inputs ([`MsisActivity`][satdrag_jax.atmosphere.msis_activity.MsisActivity]) times
``exp(d)``, on a fixed grid of steps (two a day, the sets read by cubic Hermite interpolation
within them), so the cost is smooth in every parameter.

The Jacobian is the forward-mode derivative of that discrete model, organised so that it
costs a few tangents rather than one per node of ``d``: a step within one day-interval reads
``d`` on four days only (the C1 daily series), so each step is differentiated with respect to
the state, ``ln B`` and those four days, and the sensitivity of the state to every parameter is
carried from step to step (``S <- M S + B``). That is exactly the derivative of the discrete
model (tests check it against finite differences) at 16 tangents a step with three height
nodes.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..atmosphere.correction import CorrectionTerm, height_weights
from ..atmosphere.laws import geodetic
from ..atmosphere.msis_activity import ActivityTables, MsisActivity
from ..constants import R_E_KM, hours_to_tau
from ..dynamics import exact
from ..integrate.dopri import dopri5_step
from ..params import build
from ..propagators import averaged as slow
from ..runner import prepare
from ..scenario import build_scenario
from .least_squares import value_and_jacfwd

DRAG_RADIUS_KM = R_E_KM + 400.0
"""``r1`` of the population's model (the time unit and the density's normalisation)."""

QUADRATURE_NODES = 4
"""Gauss-Legendre nodes per half-revolution: the population's orbits are near-circular
(``e < 0.02``), where the averaged rates' integrand is smooth over the revolution."""

ALTITUDE_RANGE_KM = (160.0, 1000.0)
"""The table altitudes the population's law keeps (its objects fly between): a fifth of the
full table's nodes, and a fifth of the work of each density."""

LOCAL_DAYS = 4
"""Days of ``d`` a step within one day-interval reads (the C1 series' four nodes)."""


def restrict_tables(tables: ActivityTables, lo_km: float, hi_km: float) -> ActivityTables:
    """``tables`` at the altitude nodes within ``[lo_km, hi_km]`` only (their values and
    slopes unchanged: the same spline there; beyond, the law continues linearly)."""
    keep = (tables.alt_km >= lo_km) & (tables.alt_km <= hi_km)
    return ActivityTables(*(a[..., keep] if a.shape[-1:] == tables.alt_km.shape else a
                            for a in tables))


@functools.lru_cache(maxsize=2)
def _prepared():
    sc = build_scenario("population", {
        "orbit": {"e0": 0.001, "hp0_km": 400.0},
        "atmosphere": {"model": "exponential", "r1_km": DRAG_RADIUS_KM},
        "vehicle": {"eps": 1e-5, "cx": 1.0},
        "stop": {"days": 1.0},
        "solver": {"quadrature_nodes": QUADRATURE_NODES}}, {})
    p = prepare(sc, ("orbit.e0", "orbit.hp0_km", "vehicle.eps"), "averaged")
    return p.config, {k: np.asarray(v, dtype=np.float64) for k, v in p.fixed.items()}


class Shared(NamedTuple):
    """What every object's model reads: the law's tables and daily inputs (from day 0), the
    phase of the year at day 0, and the height weights of ``d`` at the tables' altitudes."""

    tables: ActivityTables
    f107: jnp.ndarray
    f107a: jnp.ndarray
    ap: jnp.ndarray
    phase0: jnp.ndarray
    weights: jnp.ndarray
    slopes: jnp.ndarray


def shared_inputs(tables: ActivityTables, series, heights_km, phase0) -> Shared:
    """The [`Shared`][satdrag_jax.estimation.population.Shared] inputs of a population's model: ``series`` an
    [`ActivitySeries`][satdrag_jax.atmosphere.activity.ActivitySeries] from day 0, ``phase0`` its phase of the year."""
    w, ws = height_weights(heights_km, tables.alt_km)
    return Shared(jax.tree_util.tree_map(jnp.asarray, tables), jnp.asarray(series.f107),
                  jnp.asarray(series.f107a), jnp.asarray(series.ap), jnp.asarray(phase0),
                  jnp.asarray(w), jnp.asarray(ws * DRAG_RADIUS_KM))


class ObjectData(NamedTuple):
    """One object's data, padded to the population's shapes.

    Attributes:
        start: its first set's time, days after 00:00 UT of day 0.
        e0: its eccentricity there (held).
        i_deg, argp_deg: its inclination and argument of perigee there, deg (held): NRLMSIS
            is read at geodetic heights.
        a_ref: the first set's mean semi-major axis, km (``a0 = a_ref + da``).
        grid: the step ends, days after the start (0, the day centres, the last set),
            padded with the last.
        cell: for each step, the first of the ``LOCAL_DAYS`` days of ``d`` it reads.
        at: for each set, the step it lies in (padding: the last set's).
        theta: where in that step, from 0 (its start) to 1 (its end).
        a: the sets' mean semi-major axes, km, padded. w: 1 for a set, 0 for padding.
    """

    start: jnp.ndarray
    e0: jnp.ndarray
    i_deg: jnp.ndarray
    argp_deg: jnp.ndarray
    a_ref: jnp.ndarray
    grid: jnp.ndarray
    cell: jnp.ndarray
    at: jnp.ndarray
    theta: jnp.ndarray
    a: jnp.ndarray
    w: jnp.ndarray


def object_grid(start: float, t: np.ndarray, n_days: int, size: int):
    """The step ends (days after ``start``) of an object observed at ``t`` (days after it,
    ``t[0] = 0``): 0, every day centre and midnight (UT) before the last set, and the last
    set, padded to ``size`` points; each step's first day of ``d``; and each set's step and
    place in it.

    Two steps a day: a set read by the cubic Hermite interpolant of a step half a day long is
    within 0.16 m of a Dormand-Prince step ending at it (measured on six objects of the 2026
    population over six weeks, NRLMSIS alone; 0.9 m with one step a day), against TLE
    misfits of 20 m.

    Raises:
        ValueError: more points than ``size``.
    """
    centres = 0.5 * np.arange(2 * n_days) + 0.5 - start
    ends = np.union1d([0.0, t[-1]], centres[(centres > 0.0) & (centres < t[-1])])
    if ends.size > size:
        raise ValueError(f"an object's grid of {ends.size} points: more than {size}")
    grid = np.concatenate([ends, np.full(size - ends.size, ends[-1])])
    # A step [g_n, g_n+1] lies between the day centres k and k + 1, k the floor of its
    # midpoint's day coordinate (days after 00:00 UT of day 0, less a half): it reads the
    # days k - 1 .. k + 2 of d.
    mid = start + 0.5 * (grid[:-1] + grid[1:]) - 0.5
    cell = np.clip(np.floor(mid).astype(int) - 1, 0, n_days - LOCAL_DAYS)
    cell = np.append(cell, cell[-1])
    step = np.clip(np.searchsorted(ends, t, side="right") - 1, 0, max(ends.size - 2, 0))
    width = ends[np.minimum(step + 1, ends.size - 1)] - ends[step]
    theta = np.where(width > 0, (t - ends[step]) / np.where(width > 0, width, 1.0), 0.0)
    return grid, cell, step, np.clip(theta, 0.0, 1.0)


def hermite_basis(theta):
    """The cubic Hermite basis ``(h00, h10, h01, h11)`` at ``theta`` in [0, 1]."""
    t2, t3 = theta * theta, theta * theta * theta
    return 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + theta, 3 * t2 - 2 * t3, t3 - t2


def _at_sets(obj: ObjectData, dtau, values, rates):
    """Values at the sets, cubic Hermite within each step from the values and rates (per
    tau) at the step ends: ``values``, ``rates`` ``(n_grid, ...)``."""
    k = obj.at
    h00, h10, h01, h11 = hermite_basis(obj.theta)
    width = dtau[k]

    def expand(x):
        return x.reshape(x.shape + (1,) * (values.ndim - 1))

    return (expand(h00) * values[k] + expand(h10 * width) * rates[k]
            + expand(h01) * values[k + 1] + expand(h11 * width) * rates[k + 1])


def _a_km(y):
    e2 = y[exact.K] ** 2 + y[exact.Q] ** 2
    return y[exact.P] / (1.0 - e2) * DRAG_RADIUS_KM


def _base(shared: Shared, obj: ObjectData, ln_b, da, d):
    """The object's built parameters (its law with ``d``), the law, and ``eps(ln B)``."""
    config, fixed = _prepared()
    law, ln_rho1 = MsisActivity.from_tables(shared.tables, shared.f107, shared.f107a, shared.ap,
                                            shared.phase0, DRAG_RADIUS_KM, obj.start)
    # The normalisation is NRLMSIS's alone: d acts only where and when it is read.
    law = law._replace(correction=CorrectionTerm(d, shared.weights, shared.slopes))

    def eps(ln_b_):
        return jnp.exp(ln_rho1 + ln_b_) * DRAG_RADIUS_KM * 1e3 / 2.0

    a0 = obj.a_ref + da
    values = {**fixed, "orbit.e0": obj.e0, "orbit.hp0_km": a0 * (1.0 - obj.e0) - R_E_KM,
              "orbit.i0_deg": obj.i_deg, "orbit.sigma0_deg": obj.argp_deg,
              "vehicle.eps": eps(ln_b)}
    prm = build(values, config)._replace(atmosphere=geodetic(law, DRAG_RADIUS_KM))
    return config, prm, law, eps


def _stepper(config, prm, law, eps, d, shared):
    """``step(y, ln_b, block, cell, t0, t1) -> (y_new, da/dtau there)``: one Dormand-Prince
    step of the averaged rates with ``d``'s days ``cell .. cell + 3`` replaced by ``block``,
    and the rate of the mean semi-major axis (km per tau) at its end; ``rate(y, ln_b, block,
    cell)`` that rate at ``y``."""

    def rates_of(ln_b, block, cell):
        d_full = lax.dynamic_update_slice(d, block, (cell.astype(jnp.int32),
                                                     jnp.zeros((), jnp.int32)))
        law_s = law._replace(correction=CorrectionTerm(d_full, shared.weights, shared.slopes))
        p = prm._replace(eps=eps(ln_b), atmosphere=geodetic(law_s, DRAG_RADIUS_KM))
        return slow.averaged_rates(config, p, QUADRATURE_NODES)

    def a_rate(rates, y):
        return jnp.dot(jax.grad(_a_km)(y), rates(y))

    def step(y, ln_b, block, cell, t0, t1):
        rates = rates_of(ln_b, block, cell)
        y_new, _, _ = dopri5_step(lambda x, yy, args: rates(yy), t0, y, t1 - t0, None)
        return y_new, a_rate(rates, y_new)

    def rate(y, ln_b, block, cell):
        return a_rate(rates_of(ln_b, block, cell), y)

    return step, rate


def object_model(shared: Shared, obj: ObjectData, ln_b, da, d):
    """The object's mean semi-major axis (km) at its sets, from its parameters and ``d``
    (days x heights): the primal model (traceable). Two steps a day
    ([`object_grid`][satdrag_jax.estimation.population.object_grid]); a set within a step is read from its ends by cubic Hermite
    interpolation in the mean semi-major axis and its rate."""
    config, prm, law, eps = _base(shared, obj, ln_b, da, d)
    step, rate = _stepper(config, prm, law, eps, d, shared)
    tau = obj.grid * hours_to_tau(24.0, DRAG_RADIUS_KM)
    y0, _ = slow.initial_state(prm)
    n_h = d.shape[1]
    zero = jnp.zeros((), jnp.int32)

    def block_at(cell):
        return lax.dynamic_slice(d, (cell.astype(jnp.int32), zero), (LOCAL_DAYS, n_h))

    def body(y, xs):
        t0, t1, cell = xs
        y_new, r_new = step(y, ln_b, block_at(cell), cell, t0, t1)
        return y_new, (_a_km(y_new), r_new)

    _, (a, r) = lax.scan(body, y0, (tau[:-1], tau[1:], obj.cell[:-1]))
    a = jnp.concatenate([_a_km(y0)[None], a])
    r = jnp.concatenate([rate(y0, ln_b, block_at(obj.cell[0]), obj.cell[0])[None], r])
    return _at_sets(obj, jnp.diff(tau), a, r)


ORBIT = (exact.P, exact.K, exact.Q)
"""The state's components a step's rates read and the parameters move: ``tau`` is the time
itself (its sensitivity to every parameter is zero), and without a lateral force the
inclination, node and ``delta`` neither change nor enter the drag rates. Differentiating with
respect to these three only keeps every tangent out of the atmosphere's tables (they are read
at the time, which no parameter moves): the table lookups are done once, not once a tangent."""


def object_jacobian(shared: Shared, obj: ObjectData, ln_b, da, d):
    """The object's model at its sets and its Jacobian: ``(a (m,), J_own (m, 2), J_d (m,
    n_days, n_h))``, ``J_own`` in ``(ln B, da)`` (km per unit, km per km). The exact
    forward-mode derivative of the fixed-grid model with its Hermite reading at the sets,
    carried step by step (module docstring), through the components ``ORBIT`` of the state."""
    n_days, n_h = d.shape
    orbit = jnp.asarray(ORBIT)
    n_o = len(ORBIT)
    config, prm, law, eps = _base(shared, obj, ln_b, da, d)
    step, rate = _stepper(config, prm, law, eps, d, shared)
    tau = obj.grid * hours_to_tau(24.0, DRAG_RADIUS_KM)
    zero = jnp.zeros((), jnp.int32)

    def start_state(da_):
        _, p, _, _ = _base(shared, obj, ln_b, da_, d)
        return slow.initial_state(p)[0]

    def block_at(cell):
        return lax.dynamic_slice(d, (cell.astype(jnp.int32), zero), (LOCAL_DAYS, n_h))

    def place(s_d, local, cell):
        """``s_d`` (rows, days, heights) plus ``local`` on the days ``cell ..``."""
        rows = s_d.shape[0]
        part = lax.dynamic_slice(s_d, (zero, cell, zero), (rows, LOCAL_DAYS, n_h))
        return lax.dynamic_update_slice(s_d, part + local.reshape(rows, LOCAL_DAYS, n_h),
                                        (zero, cell, zero))

    y0, s_da = jax.jvp(start_state, (da,), (jnp.ones_like(da),))
    s_own0 = jnp.stack([jnp.zeros(n_o), s_da[orbit]], axis=1)
    s_d0 = jnp.zeros((n_o, n_days, n_h))
    cell0 = obj.cell[0].astype(jnp.int32)

    def rate0(v):
        return rate(y0.at[orbit].set(v[:n_o]), v[n_o], v[n_o + 1:].reshape(LOCAL_DAYS, n_h),
                    cell0)

    r0, jr0 = value_and_jacfwd(rate0, jnp.concatenate([y0[orbit], ln_b[None],
                                                       block_at(cell0).ravel()]))
    r0_own = jr0[:n_o] @ s_own0 + jnp.stack([jr0[n_o], 0.0])
    r0_d = place(jnp.einsum("j,jkl->kl", jr0[:n_o], s_d0)[None], jr0[n_o + 1:][None], cell0)[0]

    def body(carry, xs):
        y, s_own, s_d = carry
        t0, t1, cell = xs
        cell = cell.astype(jnp.int32)

        def flat(v):
            yy = y.at[orbit].set(v[:n_o])
            y_new, r_new = step(yy, v[n_o], v[n_o + 1:].reshape(LOCAL_DAYS, n_h), cell, t0, t1)
            return jnp.concatenate([y_new[orbit], r_new[None]])

        out, jac = value_and_jacfwd(flat, jnp.concatenate([y[orbit], ln_b[None],
                                                           block_at(cell).ravel()]))
        # The other components advance without the parameters (tau by the step, the rest not).
        y_new = y.at[orbit].set(out[:n_o]).at[exact.TAU].add(t1 - t0)
        m = jac[:, :n_o]  # (n_o + 1, n_o): the new orbit and the rate, by the old orbit
        direct_b = jnp.stack([jac[:, n_o], jnp.zeros(n_o + 1)], axis=1)
        both_own = m @ s_own + direct_b
        both_d = place(jnp.einsum("ij,jkl->ikl", m, s_d), jac[:, n_o + 1:], cell)
        s_own, s_d = both_own[:n_o], both_d[:n_o]
        g = jax.grad(_a_km)(y_new)[orbit]
        outs = (_a_km(y_new), g @ s_own, jnp.einsum("i,ikl->kl", g, s_d),
                out[n_o], both_own[n_o], both_d[n_o])
        return (y_new, s_own, s_d), outs

    carry0 = (y0, s_own0, s_d0)
    _, (a, a_own, a_d, r, r_own, r_d) = lax.scan(body, carry0,
                                                 (tau[:-1], tau[1:], obj.cell[:-1]))
    g0 = jax.grad(_a_km)(y0)[orbit]
    a = jnp.concatenate([_a_km(y0)[None], a])
    a_own = jnp.concatenate([(g0 @ s_own0)[None], a_own])
    a_d = jnp.concatenate([jnp.zeros((1, n_days, n_h)), a_d])
    r = jnp.concatenate([r0[None], r])
    r_own = jnp.concatenate([r0_own[None], r_own])
    r_d = jnp.concatenate([r0_d[None], r_d])
    dtau = jnp.diff(tau)
    return (_at_sets(obj, dtau, a, r), _at_sets(obj, dtau, a_own, r_own),
            _at_sets(obj, dtau, a_d, r_d))


# --- the population's data ------------------------------------------------------------------

MAX_SETS = 200
"""Sets of one object a fit uses at most (evenly thinned beyond): one compiled shape."""

MIN_SETS = 20
"""Fewest sets in the span for an object to be used."""

HEIGHTS_KM = (300.0, 450.0, 600.0)
"""Default height nodes of ``d``, km: the span of the population's perigees (280-620 km) at
150 km, a density scale height and more."""


class Population(NamedTuple):
    """The objects a population fit uses, padded to one shape, and those it leaves out.

    Attributes:
        day0: the first day (00:00 UT) of the span. n_days: its days.
        objects: the stacked [`ObjectData`][satdrag_jax.estimation.population.ObjectData] (leading axis: the objects).
        catalogue, name: per object used.
        sets: the sets each object contributes.
        left_out: ``[{"catalogue", "name", "reason"}]``.
    """

    day0: object
    n_days: int
    objects: ObjectData
    catalogue: tuple
    name: tuple
    sets: np.ndarray
    left_out: list


def population(histories, start, end) -> Population:
    """The objects of ``histories`` ([`read_histories`][satdrag_jax.estimation.histories.read_histories], or a path or list of
    them) observed in ``[start, end)`` (dates), each started at its first set there.

    An object is left out, with the reason, where it could not be read, has fewer than
    [`MIN_SETS`][satdrag_jax.estimation.population.MIN_SETS] sets in the span, or shows a manoeuvre there (the re-entry predictor's detector,
    [`detect_manoeuvres`][satdrag_jax.reentry.manoeuvres.detect_manoeuvres]).
    """
    import datetime

    from ..reentry.manoeuvres import detect_manoeuvres
    from .histories import Histories, read_histories

    if not isinstance(histories, Histories):
        histories = read_histories(histories)
    day0 = as_date(start)
    n_days = (as_date(end) - day0).days
    if n_days < LOCAL_DAYS:
        raise ValueError(f"span {day0} to {as_date(end)}: at least {LOCAL_DAYS} days are needed")
    t0 = np.datetime64(day0.isoformat(), "us")
    t1 = np.datetime64(as_date(end).isoformat(), "us")
    rows, cats, names, sets, left = [], [], [], [], []
    for h in histories.objects:
        who = {"catalogue": h.catalogue, "name": h.name}
        if h.observations is None:
            left.append({**who, "reason": f"unreadable: {h.problem}"})
            continue
        ob = h.observations
        keep = (ob.epoch >= t0) & (ob.epoch < t1)
        if int(keep.sum()) < MIN_SETS:
            left.append({**who, "reason": f"{int(keep.sum())} sets in the span, "
                         f"{MIN_SETS} needed"})
            continue
        t = (ob.epoch[keep] - t0) / np.timedelta64(86_400_000_000, "us")
        a, e, hp = ob.a_km[keep], ob.e[keep], ob.hp_km[keep]
        events = detect_manoeuvres(t, a, hp)
        if events:
            when = day0 + datetime.timedelta(days=float(events[0].t_days))
            left.append({**who, "reason": f"manoeuvres: {len(events)} found, the first "
                         f"({events[0].kind}) on {when.isoformat()}"})
            continue
        if t.size > MAX_SETS:
            idx = np.unique(np.linspace(0, t.size - 1, MAX_SETS).round().astype(int))
            t, a, e = t[idx], a[idx], e[idx]
        first = np.flatnonzero(keep)[0]
        angles = tuple(0.0 if v is None else float(v[first]) for v in (ob.i_deg, ob.argp_deg))
        rows.append(_object(t, a, e, angles, n_days))
        cats.append(h.catalogue)
        names.append(h.name)
        sets.append(t.size)
    if not rows:
        raise ValueError("no object to fit: " + "; ".join(f"{x['catalogue']}: {x['reason']}"
                                                           for x in left))
    objects = jax.tree_util.tree_map(lambda *x: np.stack(x), *rows)
    return Population(day0, n_days, objects, tuple(cats), tuple(names), np.array(sets), left)


def as_date(d):
    """A ``datetime.date`` from a date, a date-time or an ISO string (its first 10 characters)."""
    import datetime

    if isinstance(d, datetime.datetime):
        return d.date()
    if isinstance(d, datetime.date):
        return d
    return datetime.date.fromisoformat(str(d)[:10])


def _object(t, a, e, angles, n_days) -> ObjectData:
    start = float(t[0])
    rel = t - start
    grid, cell, at, theta = object_grid(start, rel, n_days, 2 * n_days + 2)
    pad = MAX_SETS - rel.size
    return ObjectData(np.float64(start), np.float64(e[0]), *map(np.float64, angles),
                      np.float64(a[0]), grid, cell,
                      np.concatenate([at, np.full(pad, at[-1])]),
                      np.concatenate([theta, np.full(pad, theta[-1])]),
                      np.concatenate([a, np.full(pad, a[-1])]),
                      np.concatenate([np.ones(rel.size), np.zeros(pad)]))


# --- the joint fit ----------------------------------------------------------------------------

PRIOR_SIGMA = 0.3
"""Prior standard deviation of ``d`` at a node: NRLMSIS misses the density by 15-30 % for
days at a time (``ln 1.35 = 0.3``)."""

PRIOR_CURVATURE = 0.2
"""Prior standard deviation of ``d``'s second difference from day to day (per day squared):
a storm's rise of 0.5-0.6 over one or two days passes (the 2026-01-20 storm), day-to-day
noise does not."""

PRIOR_HEIGHT_STEP = 0.2
"""Prior standard deviation of ``d``'s change between neighbouring height nodes."""

HUBER = 3.0
"""Sets whose misfit exceeds this many misfit scales count with a weight that falls as
``HUBER / |misfit|`` (outlying sets down-weighted)."""

SIGMA_FLOOR_KM = 0.005
"""Smallest misfit scale of an object's mean semi-major axis, km."""


def mean_free_basis(n: int) -> np.ndarray:
    """``(n, n - 1)`` orthonormal columns orthogonal to the constant: ``d = B z`` has mean
    zero in time for every ``z``."""
    q, _ = np.linalg.qr(np.concatenate([np.ones((n, 1)), np.eye(n)[:, :-1]], axis=1))
    return q[:, 1:]


def prior_rows(n_days: int, n_h: int) -> np.ndarray:
    """The prior as residual rows on ``d`` flattened day-major: amplitude, day-to-day
    curvature, and the steps between height nodes, each over its standard deviation."""
    eye = np.eye(n_days * n_h)
    rows = [eye / PRIOR_SIGMA]
    for k in range(1, n_days - 1):
        for m in range(n_h):
            r = np.zeros(n_days * n_h)
            r[(k - 1) * n_h + m], r[k * n_h + m], r[(k + 1) * n_h + m] = 1.0, -2.0, 1.0
            rows.append(r[None] / PRIOR_CURVATURE)
    for k in range(n_days):
        for m in range(n_h - 1):
            r = np.zeros(n_days * n_h)
            r[k * n_h + m], r[k * n_h + m + 1] = -1.0, 1.0
            rows.append(r[None] / PRIOR_HEIGHT_STEP)
    return np.concatenate(rows)


class PopulationFit(NamedTuple):
    """The joint fit's answer.

    Attributes:
        d: the correction ``(n_days, n_h)``. d_stderr: its standard errors.
        ln_b, da: per object. ln_b_stderr: per object.
        sigma_km: each object's misfit scale (the rms of its sets' misfits, km).
        rms_km: each object's rms misfit with the correction, km.
        iterations: Gauss-Newton iterations, all passes. cost: the last cost.
        converged: whether the last pass met its test.
    """

    d: np.ndarray
    d_stderr: np.ndarray
    ln_b: np.ndarray
    da: np.ndarray
    ln_b_stderr: np.ndarray
    sigma_km: np.ndarray
    rms_km: np.ndarray
    iterations: int
    cost: float
    converged: bool


DECREMENT_TOL = 1e-3
"""The last pass stops when the Gauss-Newton step would lower the cost (half the weighted
chi-square) by less than this: every parameter is then within a few hundredths of its
standard error of the minimum."""

PASS_RTOL = 1e-4
"""An earlier pass stops when a step would lower the cost by less than this part of it: its
answer only sets the misfit scales and weights of the next pass, which moves it again."""


@functools.lru_cache(maxsize=2)
def _functions():
    return _batched(object_model), _batched(object_jacobian)


def _batched(f):
    """``f`` vmapped over objects, jitted, and sharded over the local devices (the command
    line makes one per core): called through [`_call`][satdrag_jax.estimation.population._call], which pads the objects."""
    batch = jax.vmap(f, in_axes=(None, 0, 0, 0, None))
    devices = jax.local_devices()
    if len(devices) == 1:
        return jax.jit(batch, keep_unused=True)
    from jax.sharding import Mesh
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.array(devices, dtype=object), ("object",))
    specs = (P(), P("object"), P("object"), P("object"), P())
    return jax.jit(jax.shard_map(batch, mesh=mesh, in_specs=specs, out_specs=P("object"),
                                 check_vma=False), keep_unused=True)


def _call(f, shared, obj, ln_b, da, d):
    """``f`` of [`_batched`][satdrag_jax.estimation.population._batched] on the objects padded to a multiple of the devices
    (with copies of the last), its results cut back to the objects, as NumPy arrays."""
    n = ln_b.shape[0]
    pad = -n % jax.local_device_count()

    def padded(x):
        x = np.asarray(x)
        return jnp.asarray(np.concatenate([x, np.repeat(x[-1:], pad, axis=0)]) if pad else x)

    out = f(shared, jax.tree_util.tree_map(padded, obj), padded(ln_b), padded(da),
            jnp.asarray(d))
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], out)


def fit_population(pop: Population, shared: Shared, *, correction: bool = True,
                   ln_b0=None, passes: int = 3, max_iter: int = 30,
                   progress=None, d_fixed=None) -> PopulationFit:
    """Fit ``ln B`` and ``da`` of every object and (with ``correction``) ``d``, jointly.

    Without ``correction`` the density is NRLMSIS's times ``exp(d_fixed)`` (``(n_days, n_h)``,
    default none): each object alone, under a correction fitted elsewhere.

    Levenberg-Marquardt on the normal equations, the objects' own parameters eliminated by
    their Schur complements (a few hundred unknowns of ``d``, two per object); ``d = B z``
    with ``B`` the mean-free basis in time at each height. Passes re-estimate each object's
    misfit scale and the outlying sets' weights ([`HUBER`][satdrag_jax.estimation.population.HUBER]).
    """
    say = progress or (lambda msg: None)
    model, jac = _functions()
    obj = jax.tree_util.tree_map(jnp.asarray, pop.objects)
    n_obj = obj.start.shape[0]
    n_days, n_h = pop.n_days, shared.weights.shape[1]
    basis = mean_free_basis(n_days)
    nz = (n_days - 1) * n_h if correction else 0
    prior = prior_rows(n_days, n_h) if correction else np.zeros((0, 0))
    # d = kron(B, I) z: z is (n_days - 1, n_h), flattened day-major as d is.
    kron = np.kron(basis, np.eye(n_h)) if correction else np.zeros((0, 0))
    prior_z = prior @ kron if correction else prior
    w0 = np.asarray(obj.w)
    a_obs = np.asarray(obj.a)
    ln_b = np.full(n_obj, np.log(0.01)) if ln_b0 is None else np.asarray(ln_b0, dtype=float)
    da = np.zeros(n_obj)
    z = np.zeros(nz)
    hub = np.ones_like(w0)
    iterations, converged, cost = 0, False, np.inf

    fixed = np.zeros((n_days, n_h)) if d_fixed is None else np.asarray(d_fixed, dtype=float)
    if correction and d_fixed is not None:
        raise ValueError("d_fixed: only without correction (the fit's own d)")

    def d_of(zz):
        return (kron @ zz).reshape(n_days, n_h) if correction else fixed

    def costs(lb, dd, zz, wt):
        a = _call(model, shared, obj, lb, dd, d_of(zz))
        r = wt * (a - a_obs)
        pr = prior_z @ zz if correction else np.zeros(0)
        return 0.5 * (np.sum(r * r) + pr @ pr), a

    if ln_b0 is None:
        ln_b = _start_ln_b(model, shared, obj, a_obs, w0, n_days, n_h)
    # the first pass's scales: each object's misfit at the start (its B's error included)
    sigma = _scales(costs(ln_b, da, z, np.sqrt(w0))[1] - a_obs, w0)
    for p in range(passes):
        wt = np.sqrt(w0 * hub) / sigma[:, None]
        cost, _ = costs(ln_b, da, z, wt)
        mu = 1e-3
        last = p == passes - 1
        converged = False
        for _ in range(max_iter):
            tol = DECREMENT_TOL if last else max(DECREMENT_TOL, PASS_RTOL * cost)
            a, j_own, j_d = _call(jac, shared, obj, ln_b, da, d_of(z))
            iterations += 1
            r = wt * (a - a_obs)
            jo = wt[:, :, None] * j_own  # (n_obj, m, 2)
            jz = (wt[:, :, None] * j_d.reshape(n_obj, -1, n_days * n_h)) @ kron if correction \
                else np.zeros((n_obj, a.shape[1], 0))
            step, decrement = _gauss_newton_step(jo, jz, r, prior_z, z, mu)
            lb_t, da_t, z_t = ln_b + step[0], da + step[1], z + step[2]
            new, _ = costs(lb_t, da_t, z_t, wt)
            if np.isfinite(new) and new < cost:
                done = decrement <= tol or cost - new <= tol
                ln_b, da, z, cost = lb_t, da_t, z_t, new
                mu = max(mu / 3.0, 1e-9)
                say(f"pass {p + 1}, iteration {iterations}: cost {cost:.6g}")
                if done:
                    converged = True
                    break
            elif decrement <= tol:
                converged = True
                break
            else:
                mu *= 4.0
                if mu > 1e8:
                    converged = decrement <= 1e-6 * cost
                    break
        # the misfit scales and the outlying sets' weights, for the next pass
        _, a = costs(ln_b, da, z, wt)
        mis = a - a_obs
        sigma = _scales(mis, w0 * hub)
        u = np.abs(mis) / sigma[:, None]
        hub = np.where(u > HUBER, HUBER / np.maximum(u, 1e-300), 1.0)
    wt = np.sqrt(w0 * hub) / sigma[:, None]
    a, j_own, j_d = _call(jac, shared, obj, ln_b, da, d_of(z))
    jo = wt[:, :, None] * j_own
    jz = (wt[:, :, None] * j_d.reshape(n_obj, -1, n_days * n_h)) @ kron if correction else \
        np.zeros((n_obj, a.shape[1], 0))
    cov_own, cov_z = _posterior(jo, jz, prior_z)
    d = d_of(z)
    d_err = (np.sqrt(np.einsum("ij,jk,ik->i", kron, cov_z, kron)).reshape(n_days, n_h)
             if correction else np.full((n_days, n_h), np.nan))
    mis = a - a_obs
    rms = np.sqrt(np.sum(w0 * mis**2, axis=1) / np.sum(w0, axis=1))
    return PopulationFit(d, d_err, ln_b, da, np.sqrt(cov_own[:, 0, 0]), sigma, rms, iterations,
                         float(cost), converged)


def _scales(misfit, w) -> np.ndarray:
    """Each object's misfit scale: the weighted rms of its misfits, at least
    [`SIGMA_FLOOR_KM`][satdrag_jax.estimation.population.SIGMA_FLOOR_KM]."""
    rms = np.sqrt(np.sum(w * misfit**2, axis=1) / np.maximum(np.sum(w, axis=1), 1.0))
    return np.maximum(np.where(np.isfinite(rms), rms, 1.0), SIGMA_FLOOR_KM)


START_B = 0.01
"""The ballistic coefficient (m^2/kg) the start of ``ln B`` is scaled from."""


def _start_ln_b(model, shared, obj, a_obs, w, n_days, n_h):
    """Each object's start of ``ln B``: the decay over its sets is nearly proportional to
    ``B``, so two rescalings of [`START_B`][satdrag_jax.estimation.population.START_B] by the observed over the modelled decay
    (``d = 0``, ``da = 0``) land within a few percent."""
    n = obj.start.shape[0]
    last = np.asarray(np.sum(w, axis=1), dtype=int) - 1
    rows = np.arange(n)
    observed = a_obs[rows, 0] - a_obs[rows, last]
    ln_b = np.full(n, np.log(START_B))
    for _ in range(2):
        a = _call(model, shared, obj, ln_b, np.zeros(n), np.zeros((n_days, n_h)))
        modelled = a[rows, 0] - a[rows, last]
        ratio = observed / modelled
        ok = np.isfinite(ratio) & (ratio > 0.0)
        ln_b = ln_b + np.where(ok, np.log(np.clip(np.where(ok, ratio, 1.0), 0.1, 10.0)), 0.0)
    return ln_b


def _gauss_newton_step(jo, jz, r, prior_z, z, mu):
    """The damped Gauss-Newton step ``(d ln B, d da, d z)`` and the decrease it predicts, the
    objects' own parameters eliminated (Schur complement)."""
    # matmul (BLAS), not einsum: the (objects x sets) x nodes products are the work
    h_oo = np.matmul(jo.transpose(0, 2, 1), jo)
    g_o = np.matmul(jo.transpose(0, 2, 1), r[:, :, None])[:, :, 0]
    if jz.shape[2]:
        flat = jz.reshape(-1, jz.shape[2])
        h_oz = np.matmul(jo.transpose(0, 2, 1), jz)
        h_zz = flat.T @ flat + prior_z.T @ prior_z
        g_z = flat.T @ r.ravel() + prior_z.T @ (prior_z @ z)
    damp_o = mu * np.einsum("nii->ni", h_oo)
    h_oo_d = h_oo + damp_o[:, :, None] * np.eye(2)
    inv = np.linalg.inv(h_oo_d)
    if jz.shape[2]:
        left = np.matmul(h_oz.transpose(0, 2, 1), inv)  # (n, k, 2)
        # sum over objects of left_n @ h_oz_n, as one (k, 2n) @ (2n, k) product
        schur = left.transpose(1, 0, 2).reshape(left.shape[1], -1) @ h_oz.reshape(-1, h_oz.shape[2])
        s = h_zz + mu * np.diag(np.diag(h_zz)) - schur
        rhs = g_z - np.einsum("nki,ni->k", left, g_o)
        dz = -np.linalg.solve(s, rhs)
        do = -np.einsum("nij,nj->ni", inv, g_o + np.einsum("nik,k->ni", h_oz, dz))
    else:
        dz = np.zeros(0)
        do = -np.einsum("nij,nj->ni", inv, g_o)
    grad = np.concatenate([g_o.ravel(), g_z if jz.shape[2] else np.zeros(0)])
    step = np.concatenate([do.ravel(), dz])
    decrement = float(-0.5 * grad @ step)
    return (do[:, 0], do[:, 1], dz), abs(decrement)


def _posterior(jo, jz, prior_z):
    """The posterior covariances: each object's ``(ln B, da)`` block ``(n, 2, 2)`` and that of
    ``z``, from the Gauss-Newton curvature with the prior (misfits in units of their scales)."""
    n_obj = jo.shape[0]
    nz = jz.shape[2]
    h_oo = np.matmul(jo.transpose(0, 2, 1), jo)
    if not nz:
        return np.linalg.inv(h_oo), np.zeros((0, 0))
    h_oz = np.matmul(jo.transpose(0, 2, 1), jz)
    flat = jz.reshape(-1, nz)
    h_zz = flat.T @ flat + prior_z.T @ prior_z
    n = 2 * n_obj + nz
    h = np.zeros((n, n))
    for k in range(n_obj):
        h[2 * k:2 * k + 2, 2 * k:2 * k + 2] = h_oo[k]
        h[2 * k:2 * k + 2, 2 * n_obj:] = h_oz[k]
        h[2 * n_obj:, 2 * k:2 * k + 2] = h_oz[k].T
    h[2 * n_obj:, 2 * n_obj:] = h_zz
    cov = np.linalg.inv(h)
    own = np.stack([cov[2 * k:2 * k + 2, 2 * k:2 * k + 2] for k in range(n_obj)])
    return own, cov[2 * n_obj:, 2 * n_obj:]
