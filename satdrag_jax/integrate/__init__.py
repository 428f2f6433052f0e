"""Integrators that know nothing about satellites: ``f(x, y, args) -> dy/dx`` and a stop event.

- [`satdrag_jax.integrate.rk4`][satdrag_jax.integrate.rk4]: fixed-step RK4 segments (``lax.scan``);
- [`satdrag_jax.integrate.events`][satdrag_jax.integrate.events]: locating a stop inside the step where it occurs;
- [`satdrag_jax.integrate.dopri`][satdrag_jax.integrate.dopri]: the adaptive Dormand-Prince 5(4) solver with dense
  output and events, for the averaged models;
- [`satdrag_jax.integrate.diffrax_adapter`][satdrag_jax.integrate.diffrax_adapter]: diffrax's adaptive Dopri8 with a bracketed
  root finder, for the exact model's drag arcs;
- [`satdrag_jax.integrate.collocation`][satdrag_jax.integrate.collocation]: Gauss-Legendre collocation by Picard iteration.
"""
