"""Shared by the hardening tests (test_properties.py, test_edge_cases.py): one base scenario
per family and one set of varied keys, so that each model compiles ONE batched function for
all of them (``run_batch`` caches it per static configuration and set of keys), and every
random or extreme scenario is a member of a batch of :data:`N`.

Family "time" (models exact, averaged, laplace): a time stop (``stop.days``), so that every
run is short; the perigee-altitude stop sits below the surface (re-entry comes first) unless a
member sets it. Family "e" (model analytic, whose closed forms stop at ``stop.e``).
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

import numpy as np

import satdrag_jax as sd
from satdrag_jax.constants import R_E_KM

#: Members per batch call: every call has this shape, so no call recompiles.
N = 32

_TEXT = {
    "time": """
name = "hardening-time"
[orbit]
e0 = 0.2
hp0_km = 200.0
sigma0_deg = 0.0
theta0_deg = 0.0
i0_deg = 45.0
node0_deg = 0.0
[atmosphere]
r1_km = 6520.0
H_km = 20.0
[vehicle]
eps = 1.0e-4
cx = 1.0
cy = 0.0
cn = 0.5
[stop]
days = 1.0
perigee_altitude_km = -100.0
""",
    "e": """
name = "hardening-e"
[orbit]
e0 = 0.2
hp0_km = 200.0
i0_deg = 45.0
[atmosphere]
r1_km = 6520.0
H_km = 20.0
[vehicle]
eps = 1.0e-4
cx = 1.0
cn = 0.5
[stop]
e = 0.1
""",
}

#: The keys every batch of a family varies (always all of them, so one compiled function).
VARY = {
    "time": ("orbit.e0", "orbit.hp0_km", "orbit.sigma0_deg", "orbit.theta0_deg", "orbit.i0_deg",
             "orbit.node0_deg", "atmosphere.H_km", "atmosphere.r1_km", "vehicle.eps",
             "vehicle.cx", "vehicle.cy", "vehicle.cn", "stop.days", "stop.perigee_altitude_km",
             "solver.cutoff"),
    "e": ("orbit.e0", "orbit.hp0_km", "orbit.sigma0_deg", "orbit.i0_deg", "orbit.node0_deg",
          "atmosphere.H_km", "vehicle.eps", "vehicle.cx", "vehicle.cy", "vehicle.cn", "stop.e"),
}

FAMILY = {"exact": "time", "averaged": "time", "laplace": "time", "analytic": "e"}

#: Static configurations of the "time" family besides the base one (test_properties.py):
#: ``(model, static overrides)``, each one more compiled batched function, so few, each
#: covering several static choices at once (lift controls, atmospheres, solvers).
VARIANTS = {
    "rk4-raise-piecewise": ("exact", (("solver.method", "rk4"),
                                      ("vehicle.control", "perigee-raise"),
                                      ("atmosphere.model", "piecewise-exponential"))),
    "adaptive-lower": ("exact", (("solver.method", "adaptive"),
                                 ("vehicle.control", "perigee-lower"), ("vehicle.cn", 0.0))),
    "averaged-raise-piecewise": ("averaged", (("vehicle.control", "perigee-raise"),
                                              ("atmosphere.model", "piecewise-exponential"))),
}

FIELDS = ("status", "revolutions", "t_hours", "e", "p_km", "rp_km", "drp_km", "hp_km",
          "sigma_deg", "i_deg", "node_deg", "omega_deg", "lambda_p_min", "in_validity")

_dir = Path(tempfile.mkdtemp(prefix="satdrag-hardening-"))
atexit.register(shutil.rmtree, _dir, ignore_errors=True)


@functools.cache
def base(family: str, static: tuple = ()) -> sd.Scenario:
    """The family's base scenario, with the static overrides ``static`` (pairs) if any."""
    if static:
        return base(family).replace(**dict(static))
    path = _dir / f"{family}.toml"
    path.write_text(_TEXT[family])
    return sd.load_scenario(path)


def varied(family: str, static: tuple = ()) -> tuple[str, ...]:
    """The keys a batch varies: the family's, except that under a lift control the size of
    the switched lift ``vehicle.c1`` varies in place of ``vehicle.cy`` (which must be 0), and
    with the lateral force off (``vehicle.cn`` = 0 in ``static``) cn does not vary."""
    s = dict(static)
    keys = list(VARY[family])
    if s.get("vehicle.control", "none") != "none":
        keys[keys.index("vehicle.cy")] = "vehicle.c1"
    if s.get("vehicle.cn", None) == 0.0:
        keys.remove("vehicle.cn")
    return tuple(keys)


def defaults(family: str, static: tuple = ()) -> dict[str, float]:
    v = base(family, static).values
    return {k: float(v[k]) for k in varied(family, static)}


def run_members(model: str, members: list[dict], static: tuple = ()) -> dict[str, np.ndarray]:
    """Every member (a dict of some of the family's keys; the rest take the base values)
    through the model's one batched function, :data:`N` at a time. Returns the result fields
    as arrays, the inputs as ``"in:KEY"`` arrays, and ``status_name``. ``static``: static
    overrides of the base scenario (pairs; see :data:`VARIANTS` and :func:`varied`)."""
    family = FAMILY[model]
    d = defaults(family, static)
    for m in members:
        unknown = set(m) - set(d)
        assert not unknown, unknown
    rows = [{**d, **m} for m in members]
    pad = -len(rows) % N
    rows += [d] * pad
    out: dict[str, list] = {f: [] for f in FIELDS}
    for s in range(0, len(rows), N):
        chunk = rows[s:s + N]
        varying = {k: np.array([r[k] for r in chunk], dtype=np.float64) for k in d}
        res = sd.run_batch(base(family, static), varying, model=model)
        for f in FIELDS:
            out[f].append(np.asarray(getattr(res, f)))
    n = len(members)
    res = {f: np.concatenate(v)[:n] for f, v in out.items()}
    for k in d:
        res["in:" + k] = np.array([r[k] for r in rows[:n]], dtype=np.float64)
    res["status_name"] = np.array([sd.STATUS_NAMES[int(s)] for s in res["status"]])
    return res


def initial_elements(res: dict) -> dict[str, np.ndarray]:
    """Initial p, e, a, perigee and apogee radii (km) of the members (family "time"/"e")."""
    e0 = res["in:orbit.e0"]
    rp0 = R_E_KM + res["in:orbit.hp0_km"]
    p0 = rp0 * (1.0 + e0)
    return {"e": e0, "p": p0, "rp": rp0, "a": p0 / (1.0 - e0**2), "ra": p0 / (1.0 - e0)}


def final_elements(res: dict) -> dict[str, np.ndarray]:
    e, p = res["e"], res["p_km"]
    return {"e": e, "p": p, "rp": res["rp_km"], "a": p / (1.0 - e**2), "ra": p / (1.0 - e)}


#: Round-off of a, r_p, r_a computed in km from an end state (a few ulps, amplified by
#: 1 / (1 - e^2)).
ROUND = 1e-13


def one_revolution_bound(x0, d_av, n_av, drp_av, H_km):
    """The first-order averaging bound on ``|x_exact - x_averaged|`` for an element whose rate
    has one sign along the orbit (derived in test_properties.py,
    ``test_averaged_within_first_order_bound_of_exact``): one revolution's change at the end
    of the run, ``|d_av| / n_av * exp(|drp_av| / H)``, times ``1 + (|drp_av| / n_av) / H``,
    plus round-off."""
    per_rev_drp = np.abs(drp_av) / n_av
    step = np.abs(d_av) / n_av * np.exp(np.abs(drp_av) / H_km)
    return step * (1.0 + per_rev_drp / H_km) + ROUND * np.abs(x0)
