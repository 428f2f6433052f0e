"""satdrag_jax: orbit evolution of artificial satellites under aerodynamic forces, in JAX.

Implements "Asymptotic methods of integrating the equations of motion of artificial earth
satellites in the presence of aerodynamic forces": the exact equations in osculating elements
(1.5)-(1.8), (3.1). Every model is jitted, vmappable and differentiable, and computes in
float64: enable it before use with ``jax.config.update("jax_enable_x64", True)`` (the
``satdrag`` command does this itself).

Public API:
    load_scenario, Scenario, ScenarioError, builtin_names: the scenario file.
    run, run_batch, as_function, Result, MODELS, STATUS_NAMES: the models.
"""

from .models import MODELS, STATUS_NAMES, Result, as_function, run, run_batch
from .scenario import Scenario, ScenarioError, builtin_names, load_scenario

__all__ = [
    "MODELS",
    "STATUS_NAMES",
    "Result",
    "Scenario",
    "ScenarioError",
    "as_function",
    "builtin_names",
    "load_scenario",
    "run",
    "run_batch",
]
__version__ = "0.1.0"
