"""satdrag_jax: orbit evolution of artificial satellites under aerodynamic forces, in JAX.

Implements "Asymptotic methods of integrating the equations of motion of artificial earth
satellites in the presence of aerodynamic forces": the exact equations in osculating elements
(1.5)-(1.8), (3.1), their numerical average, the asymptotic averaged system (1.16)-(1.19),
(2.2)-(2.4), (3.2), the closed forms (1.23)-(1.26), (2.5)-(2.8), (3.3)-(3.4), and the motion
about the centre of mass of section 4. Every model is jitted, vmappable and differentiable,
and computes in float64: enable it before use with
``jax.config.update("jax_enable_x64", True)`` (the ``satdrag`` command does this itself).

Public API:
    load_scenario, Scenario, ScenarioError, builtin_names: the scenario file.
    run, run_batch, as_function, Result, MODELS, STATUS_NAMES: the models.
    sweep, monte_carlo: batch studies (chunked, resumable, sharded).
    load_observations, Observations, ObservationError: observed decay (TLE, CSV).
    least_squares: the fitting core (Levenberg-Marquardt, Gauss-Newton uncertainties).
    stationary_regimes, run_attitude, plot_phase_plane: section 4.
    optimize_control: a smooth lift schedule tuned by gradient, against the control (2.1).

Units: the entry points that take a scenario take and return its units (km, hours or days,
deg, kg/m^3, as the key and field names say: ``H_km``, ``t_hours``, ``sigma_deg``);
``stationary_regimes`` takes the nondimensional coefficients of (4.12); the modules below
them (``analytic``, ``dynamics``, ``kepler``) work in the paper's nondimensional units:
lengths over ``r1``, time ``tau = t sqrt(mu / r1^3)``, density over ``rho1``, angles in rad.
"""

from .attitude import plot_phase_plane, run_attitude
from .control import optimize_control
from .dynamics.attitude import stationary_regimes
from .fit import least_squares
from .models import MODELS, STATUS_NAMES, Result, as_function, run, run_batch
from .observations import ObservationError, Observations, load_observations
from .scenario import Scenario, ScenarioError, builtin_names, load_scenario
from .study import monte_carlo, sweep

__all__ = [
    "MODELS",
    "STATUS_NAMES",
    "ObservationError",
    "Observations",
    "Result",
    "Scenario",
    "ScenarioError",
    "as_function",
    "builtin_names",
    "least_squares",
    "load_observations",
    "load_scenario",
    "monte_carlo",
    "optimize_control",
    "plot_phase_plane",
    "run",
    "run_attitude",
    "run_batch",
    "stationary_regimes",
    "sweep",
]
__version__ = "0.1.0"
