"""From scenario values to the nondimensional parameters the models use.

[`split`][satdrag_jax.params.split] separates a [`Scenario`][satdrag_jax.scenario.Scenario] into a static
[`Config`][satdrag_jax.params.Config] (strings and integers: what to compile) and a dict of float values (what can
be swept, traced and differentiated). [`build`][satdrag_jax.params.build] turns those values into a
[`Params`][satdrag_jax.params.Params] pytree with pure ``jax.numpy`` arithmetic, so a gradient with respect to
``atmosphere.H_km`` or ``orbit.e0`` flows through the unit conversions.

The msis atmosphere is the one static table: its activity (F10.7, its 81-day mean, Ap, the
day of the year) is part of the [`Config`][satdrag_jax.params.Config], its profile is computed once per activity
with pymsis ([`msis_table`][satdrag_jax.atmosphere.msis.msis_table], cached) and enters [`build`][satdrag_jax.params.build] as
constants, normalised at the traced ``r1``. With ``atmosphere.activity = "history"`` the
config holds the history's start date and Ap instead, and the tables over NRLMSIS's daily
inputs with the inputs of every day enter as constants ([`msis_history_atmosphere`][satdrag_jax.params.msis_history_atmosphere]); the start
within the history, ``atmosphere.date_offset_days``, is traced. Either is read at geodetic
heights, above the WGS-84 ellipsoid, as NRLMSIS defines them
([`Geodetic`][satdrag_jax.atmosphere.laws.Geodetic]): the models take each point's latitude from the orbit's
inclination and argument of latitude.
"""

from __future__ import annotations

import datetime
import functools
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from .atmosphere.activity import activity_series
from .atmosphere.laws import (
    Exponential,
    Geodetic,
    PiecewiseExponential,
    TabulatedLogSpline,
    geodetic,
)
from .atmosphere.msis import msis_flux_nodes, msis_table
from .atmosphere.msis_activity import MsisActivity, day_of_year_phase, msis_activity_tables
from .atmosphere.space_weather import SpaceWeatherError
from .constants import HOURS_PER_DAY, R_E_KM, hours_to_tau
from .scenario import (
    Scenario,
    apsides_eccentricity,
    check_space_weather_current,
    density_correction,
    geomagnetic_history,
    history_activity,
    msis_activity,
    msis_history,
)
from .schema import MSIS_ACTIVITY_KEYS, SIZE_KEYS, ScenarioError

DEG = jnp.pi / 180.0


class Config(NamedTuple):
    """Static (compile-time) choices of a scenario.

    Each field is the scenario key it comes from (``vehicle.control``, ``atmosphere.model``,
    ``solver.*``; ``size_key`` the one of ``orbit.p0_km``/``rp0_km``/``hp0_km`` given,
    ``eps_given`` whether ``vehicle.eps`` is given rather than its factors). ``rtol``,
    ``atol`` and ``averaged_rtol`` are nondimensional (the state is nondimensional).
    """

    control: str
    atmosphere: str
    size_key: str
    eps_given: bool
    method: str
    steps_per_rev: int
    max_revolutions: int
    rtol: float
    atol: float
    lateral: bool  # whether the lateral force (3.1) is on (cn != 0, or cn varies)
    time_stop: bool  # whether stop.days is set (a time stop may then fall in a coast)
    quadrature_nodes: int = 16  # Gauss-Legendre nodes per half-revolution (averaged model)
    averaged_rtol: float = 1e-7  # tolerance of the averaged models' adaptive solver
    collocation_nodes: int = 16  # Gauss nodes per half drag arc (exact model, "collocation")
    collocation_iterations: int = 2  # Picard sweeps per half drag arc (one more when cold)
    analytic_order: int = 2  # closed forms: 2 = (1.23), (1.26); 1 = El'iasberg's first order
    # atmosphere "msis": (F10.7 sfu, 81-day mean F10.7 sfu, Ap, day of year or None = annual)
    msis: tuple | None = None
    # atmosphere "msis" with activity "history": (start date YYYY-MM-DD, Ap, SpaceWeather). The
    # file's object is part of the key of every compiled function that bakes its flux history
    # in as a constant: another file, or the same file changed, compiles anew.
    msis_history: tuple | None = None
    # with it, whether the density follows the file's daily Ap (atmosphere.geomagnetic)
    msis_ap_history: bool = False
    # with it, the DensityCorrection of atmosphere.correction (hashed by identity, so by the
    # file), or None
    msis_correction: object = None


class Params(NamedTuple):
    """Nondimensional parameters of one trajectory (lengths in ``r1``, time in ``tau``).

    Attributes:
        p0, e0, sigma0, theta0, i0, node0: initial elements (angles in rad).
        atmosphere: the density law and its parameters (an msis law read at geodetic
            heights, [`Geodetic`][satdrag_jax.atmosphere.laws.Geodetic]).
        eps, cx, cy, cn, c1: small parameter (1.4) and aerodynamic coefficients.
        r1_km: drag radius, km (for converting results back).
        r_earth: Earth's radius over ``r1`` (re-entry when the perigee falls below it).
        e_stop, rp_stop, tau_stop: stop conditions: eccentricity, perigee radius over
            ``r1``, time in ``tau`` (``-inf``/``inf`` where not set).
        cutoff: the drag arc ends where density < exp(-cutoff) x perigee density.
        valid: whether the values are physically admissible (checked inside jit for batches).
    """

    p0: jnp.ndarray
    e0: jnp.ndarray
    sigma0: jnp.ndarray
    theta0: jnp.ndarray
    i0: jnp.ndarray
    node0: jnp.ndarray
    atmosphere: Exponential | PiecewiseExponential | Geodetic
    eps: jnp.ndarray
    cx: jnp.ndarray
    cy: jnp.ndarray
    cn: jnp.ndarray
    c1: jnp.ndarray
    r1_km: jnp.ndarray
    r_earth: jnp.ndarray
    e_stop: jnp.ndarray
    rp_stop: jnp.ndarray
    tau_stop: jnp.ndarray
    cutoff: jnp.ndarray
    valid: jnp.ndarray


def split(scenario: Scenario) -> tuple[Config, dict[str, float]]:
    """Static configuration and float values (dotted keys) of a scenario.

    The values keep the scenario's units (``_km``, ``_deg``, ``_days``, ``_kg_m3``, ...);
    [`build`][satdrag_jax.params.build] converts them. The msis activity keys go into the config, not the values.

    Raises:
        StaleSpaceWeatherError: a dated NRLMSIS scenario that starts after what its
            space-weather file observed
            ([`check_space_weather_current`][satdrag_jax.scenario.check_space_weather_current]).
    """
    v = scenario.values
    check_space_weather_current(v)  # every run of a dated NRLMSIS scenario comes here
    history = v["atmosphere.model"] == "msis" and history_activity(v)
    config = Config(
        control=v["vehicle.control"],
        atmosphere=v["atmosphere.model"],
        size_key=next(k for k in SIZE_KEYS if k in v),
        eps_given="vehicle.eps" in v,
        method=v["solver.method"],
        steps_per_rev=int(v["solver.steps_per_rev"]),
        max_revolutions=int(v["solver.max_revolutions"]),
        rtol=float(v["solver.rtol"]),
        atol=float(v["solver.atol"]),
        lateral=v["vehicle.cn"] != 0.0,
        time_stop="stop.days" in v,
        quadrature_nodes=int(v["solver.quadrature_nodes"]),
        collocation_nodes=int(v["solver.collocation_nodes"]),
        collocation_iterations=int(v["solver.collocation_iterations"]),
        averaged_rtol=float(v["solver.averaged_rtol"]),
        analytic_order=int(v["solver.analytic_order"]),
        msis=msis_activity(v) if v["atmosphere.model"] == "msis" and not history else None,
        msis_history=msis_history(v) if history else None,
        msis_ap_history=bool(history and geomagnetic_history(v)),
        msis_correction=density_correction(v) if history else None,
    )
    # The activity keys are static (in the config): they select a table, they are not traced.
    values = {k: float(x) for k, x in v.items()
              if isinstance(x, float) and k not in MSIS_ACTIVITY_KEYS}
    return config, values


def msis_atmosphere(config: Config, r1_km):
    """The msis profile of ``config.msis`` normalised at ``r1_km``, and ``ln rho(r1)`` (kg/m^3).

    Args:
        config: a [`Config`][satdrag_jax.params.Config] with ``msis = (f107 sfu, f107a sfu, ap, day_of_year)``.
        r1_km: the drag radius, km (traceable).

    Returns:
        ``(TabulatedLogSpline, ln_rho1)``: radii over ``r1``, densities over ``rho(r1)``, and
        ``ln`` of ``rho(r1)`` in kg/m^3.

    Raises:
        ScenarioError: if the package pymsis is not installed.
    """
    try:
        table = msis_table(*config.msis)
    except ImportError as exc:
        raise ScenarioError(f"atmosphere.model = 'msis': {exc}") from None
    atm = TabulatedLogSpline.from_km(R_E_KM + table.alt_km, table.ln_rho, table.slope_per_km, r1_km)
    ln_rho1 = (table.ln_rho[0] - atm.ln_rho_nodes[0])  # the shift that normalised it at r1
    return atm, ln_rho1


def msis_history_atmosphere(config: Config, r1_km, start_days=0.0, flux_exponent=0.0,
                            flux_curvature=0.0, reference_days=None):
    """The msis law driven by the daily activity of ``config.msis_history``, and ``ln rho1``.

    NRLMSIS's daily inputs from the history's date to the end of the space-weather file
    ([`activity_series`][satdrag_jax.atmosphere.activity.activity_series], as the file knows
    them: observed, then its own daily and monthly predictions): the F10.7 of the day before,
    the mean of the 81 days before, and, with ``config.msis_ap_history``, the daily Ap (else
    the scenario's fixed Ap); the season of each day. Read through the tables of
    [`msis_activity_tables`][satdrag_jax.atmosphere.msis_activity.msis_activity_tables] (cached) by
    [`MsisActivity`][satdrag_jax.atmosphere.msis_activity.MsisActivity].

    Args:
        config: a [`Config`][satdrag_jax.params.Config] with ``msis_history = (date, ap, space_weather)``.
        r1_km: the drag radius, km (traceable).
        start_days: the run starts this many days after 00:00 UT of the date (traceable).
        flux_exponent: the correction ``(F / F(0))**flux_exponent`` to NRLMSIS's density
            (traceable; 0: none).
        flux_curvature: its second order, the factor ``exp(flux_curvature ln(F / F(0))**2)``
            (traceable; 0: none).
        reference_days: when the density is normalised and ``F(0)`` taken, days after
            00:00 UT of the date (traceable; ``None``: ``start_days``).

    Returns:
        ``(MsisActivity, ln_rho1)``: radii over ``r1``, densities over ``rho(r1)`` at the
        reference time, and ``ln`` of that ``rho(r1)`` in kg/m^3.

    Raises:
        ScenarioError: if the package pymsis is not installed.
    """
    date, ap, sw = config.msis_history
    series, tables = msis_history_inputs(date, ap, sw, config.msis_ap_history)
    ap_daily = series.ap if config.msis_ap_history else np.full(series.n_days, ap)
    corr = config.msis_correction
    term = None if corr is None else corr.term(datetime.date.fromisoformat(date),
                                               series.n_days, tables.alt_km, r1_km)
    return MsisActivity.from_tables(tables, series.f107, series.f107a, ap_daily,
                                    day_of_year_phase(series.day0), r1_km, start_days,
                                    flux_exponent, flux_curvature, reference_days,
                                    correction=term)


@functools.lru_cache(maxsize=8)
def msis_history_inputs(date: str, ap: float, sw, ap_history: bool):
    """The daily inputs of a dated msis history from ``date`` to the file's end, and the
    tables that cover them: ``(ActivitySeries, ActivityTables)``.

    Raises:
        ScenarioError: no space weather for the date, or no pymsis.
    """
    first = datetime.date.fromisoformat(date)
    try:
        series = activity_series(sw, first, (sw.end_date - first).days)
        offsets = series.f107 - series.f107a
        tables = msis_activity_tables(
            msis_flux_nodes(float(series.f107a.min()), float(series.f107a.max())),
            float(offsets.min()), float(offsets.max()))
    except ImportError as exc:
        raise ScenarioError(f"atmosphere.model = 'msis': {exc}") from None
    except SpaceWeatherError as exc:
        raise ScenarioError(f"atmosphere.date = {date!r}: {exc}") from None
    return series, tables


def stored_values(values: Mapping[str, Any]) -> Mapping[str, Any]:
    """``values`` with the keys in the users' terms replaced by the paper-terms keys they give
    ([`ALTERNATIVE_KEYS`][satdrag_jax.schema.ALTERNATIVE_KEYS]), as the scenario file replaces
    them, so that a study or a gradient can vary them by their own names:
    ``vehicle.cd`` is ``vehicle.cx``, and ``orbit.ha0_km`` (km) gives ``orbit.e0`` with the
    perigee of ``orbit.hp0_km`` or ``orbit.rp0_km``
    ([`apsides_eccentricity`][satdrag_jax.scenario.apsides_eccentricity]). A key in the users'
    terms wins over a value of the key it gives. Plain arithmetic: traceable, and on NumPy
    arrays as well."""
    if "vehicle.cd" not in values and "orbit.ha0_km" not in values:
        return values
    out = dict(values)
    if "vehicle.cd" in out:
        out["vehicle.cx"] = out.pop("vehicle.cd")
    if "orbit.ha0_km" in out:
        ha0 = out.pop("orbit.ha0_km")
        rp = R_E_KM + out["orbit.hp0_km"] if "orbit.hp0_km" in out else out["orbit.rp0_km"]
        out["orbit.e0"] = apsides_eccentricity(rp, R_E_KM + ha0)
    return out


def build(values: dict, config: Config) -> Params:
    """Nondimensional [`Params`][satdrag_jax.params.Params] from float values keyed by dotted scenario keys.

    Pure ``jax.numpy``: traceable, vmappable and differentiable in every value. Lengths are
    divided by ``r1`` (``atmosphere.r1_km``), angles converted from deg to rad,
    ``stop.days`` to ``tau``; without ``vehicle.eps``, ``eps = rho1 r1 S / (2 m)``, eq. (1.4),
    from ``rho1_kg_m3`` (kg/m^3), ``r1`` in m, ``area_m2`` (m^2) and ``mass_kg`` (kg), or
    ``eps = rho1 r1 / (2 B)`` from the ballistic coefficient ``bc_kg_m2`` (kg/m^2, ``cx`` 1).
    ``vehicle.cd`` and ``orbit.ha0_km`` stand for ``vehicle.cx`` and ``orbit.e0``
    ([`stored_values`][satdrag_jax.params.stored_values]). Inadmissible values are not an
    error here: they make ``Params.valid`` false, which the models turn into status 3
    (invalid).

    Raises:
        ScenarioError: if an msis activity key is among ``values`` (it is static), or the
            msis atmosphere is used without the package pymsis.
    """
    for key in MSIS_ACTIVITY_KEYS:
        if key in values:
            raise ScenarioError(
                f"{key}: the msis profile is tabulated for one activity when the scenario is "
                "split; it cannot be varied or differentiated (run one scenario per value)"
            )
    f = {k: jnp.asarray(x, dtype=jnp.float64) for k, x in stored_values(values).items()}
    r1 = f["atmosphere.r1_km"]
    if config.msis_history is not None:
        atmosphere, ln_rho1 = msis_history_atmosphere(
            config, r1, f.get("atmosphere.date_offset_days", 0.0),
            f.get("atmosphere.flux_exponent", 0.0), f.get("atmosphere.flux_curvature", 0.0),
            f.get("atmosphere.reference_offset_days"))
    elif config.atmosphere == "msis":
        atmosphere, ln_rho1 = msis_atmosphere(config, r1)
    if config.atmosphere == "msis":  # NRLMSIS's heights are above the ellipsoid
        atmosphere = geodetic(atmosphere, r1)
    elif config.atmosphere == "exponential":
        atmosphere = Exponential(h=f["atmosphere.H_km"] / r1)
    else:
        atmosphere = PiecewiseExponential.standard(r1, R_E_KM)
    e0 = f["orbit.e0"]
    if config.size_key == "orbit.p0_km":
        p0_km = f["orbit.p0_km"]
    elif config.size_key == "orbit.rp0_km":
        p0_km = f["orbit.rp0_km"] * (1.0 + e0)
    else:
        p0_km = (R_E_KM + f["orbit.hp0_km"]) * (1.0 + e0)
    if config.eps_given:
        eps = f["vehicle.eps"]
    else:  # eq. (1.4): rho1 [kg/m^3] * r1 [m] * S [m^2] / (2 m [kg])
        # Without rho1_kg_m3 (msis only: the scenario checks it) NRLMSIS's density at r1.
        rho1 = f["vehicle.rho1_kg_m3"] if "vehicle.rho1_kg_m3" in f else jnp.exp(ln_rho1)
        if "vehicle.bc_kg_m2" in f:  # B = m / (Cd S) holds Cd too: cx is 1 beside it
            eps = rho1 * r1 * 1e3 / (2.0 * f["vehicle.bc_kg_m2"])
        else:
            eps = rho1 * r1 * 1e3 * f["vehicle.area_m2"] / (2.0 * f["vehicle.mass_kg"])
    inf = jnp.asarray(jnp.inf, dtype=jnp.float64)
    e_stop = f.get("stop.e", -inf)
    hp_stop = f.get("stop.perigee_altitude_km")
    rp_stop = -inf if hp_stop is None else (R_E_KM + hp_stop) / r1
    days = f.get("stop.days")
    tau_stop = inf if days is None else hours_to_tau(days * HOURS_PER_DAY, r1)
    h = f["atmosphere.H_km"] / r1
    p0 = p0_km / r1
    r_earth = R_E_KM / r1
    cut = f["solver.cutoff"]
    valid = (
        (e0 >= 0.0) & (e0 < 1.0) & (h > 0.0) & (eps >= 0.0) & (p0 > 0.0) & (r1 > 0.0)
        & (p0 / (1.0 + e0) > r_earth) & (f["vehicle.cx"] >= 0.0) & (f["vehicle.c1"] >= 0.0)
        # The scenario's rule stop.e <= e0, for a batch member too (the run stops when e
        # falls to stop.e).
        & (e_stop <= e0)
    )
    finite = jnp.all(jnp.isfinite(jnp.stack([e0, p0, h, eps, r1, f["vehicle.cx"], f["vehicle.cy"], f["vehicle.cn"]])))
    return Params(
        p0=p0, e0=e0, sigma0=f["orbit.sigma0_deg"] * DEG, theta0=f["orbit.theta0_deg"] * DEG,
        i0=f["orbit.i0_deg"] * DEG, node0=f["orbit.node0_deg"] * DEG,
        atmosphere=atmosphere,
        eps=eps, cx=f["vehicle.cx"], cy=f["vehicle.cy"], cn=f["vehicle.cn"], c1=f["vehicle.c1"],
        r1_km=r1, r_earth=r_earth, e_stop=e_stop, rp_stop=rp_stop, tau_stop=tau_stop,
        cutoff=cut, valid=valid & finite,
    )
