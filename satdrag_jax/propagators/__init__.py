"""Propagators: a scenario's parameters carried from the initial state to a stop.

- [`satdrag_jax.propagators.exact`][satdrag_jax.propagators.exact]: the exact equations, revolution by revolution;
- [`satdrag_jax.propagators.averaged`][satdrag_jax.propagators.averaged]: an averaged system ("averaged" or "laplace") on the
  slow time scale;
- [`satdrag_jax.propagators.analytic`][satdrag_jax.propagators.analytic]: the closed forms (1.23)-(1.26), (2.5)-(2.8),
  (3.3)-(3.4);
- [`satdrag_jax.propagators.attitude`][satdrag_jax.propagators.attitude]: the rotation about the centre of mass, section 4.
"""
