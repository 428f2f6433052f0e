"""Re-entry prediction for real objects: manoeuvre detection, the fit, the ensemble window.

- [`satdrag_jax.reentry.predict`][satdrag_jax.reentry.predict]: [`predict_reentry`][satdrag_jax.reentry.predict.predict_reentry], the method and its result.
- [`satdrag_jax.reentry.manoeuvres`][satdrag_jax.reentry.manoeuvres]: what drag cannot do, found in the element history.
- [`satdrag_jax.reentry.model`][satdrag_jax.reentry.model]: the averaged decay under NRLMSIS 2.1 that both use.
"""

from .manoeuvres import Manoeuvre, detect_manoeuvres, free_decay_start
from .predict import STATUSES, ReentryError, ReentryPrediction, predict_reentry

__all__ = [
           "STATUSES",
           "Manoeuvre",
           "ReentryError",
           "ReentryPrediction",
           "detect_manoeuvres",
           "free_decay_start",
           "predict_reentry",
]
