"""The atmosphere: density laws, the NRLMSIS 2.1 tables and the space weather that drives them.

- [`satdrag_jax.atmosphere.laws`][satdrag_jax.atmosphere.laws]: the density laws as pytrees (exponential (1.3),
  piecewise exponential, tabulated log-spline, a law scaled by a factor of time, a law read
  at geodetic heights);
- [`satdrag_jax.atmosphere.msis`][satdrag_jax.atmosphere.msis]: the global-mean NRLMSIS 2.1 profile tabulated once
  per activity;
- [`satdrag_jax.atmosphere.msis_activity`][satdrag_jax.atmosphere.msis_activity]: the law of a dated run, NRLMSIS driven by its
  daily inputs, and its tables;
- [`satdrag_jax.atmosphere.activity`][satdrag_jax.atmosphere.activity]: those daily inputs as known on a date, the
  forecast after it and an ensemble's futures;
- [`satdrag_jax.atmosphere.space_weather`][satdrag_jax.atmosphere.space_weather]: the space-weather file.
"""

from .activity import ActivitySeries, activity_series
from .laws import (
    Exponential,
    FactorHistory,
    Geodetic,
    LogDensityTable,
    PiecewiseExponential,
    Scaled,
    TabulatedLogSpline,
)
from .msis import msis_table
from .msis_activity import MsisActivity

__all__ = [
    "ActivitySeries",
    "Exponential",
    "FactorHistory",
    "Geodetic",
    "LogDensityTable",
    "MsisActivity",
    "PiecewiseExponential",
    "Scaled",
    "TabulatedLogSpline",
    "activity_series",
    "msis_table",
]
