"""The equations, nondimensional (lengths in ``r1``, time ``tau``, density over ``rho1``).

- [`satdrag_jax.dynamics.exact`][satdrag_jax.dynamics.exact]: the equations (1.5)-(1.8), (3.1) in osculating elements;
- [`satdrag_jax.dynamics.averaged`][satdrag_jax.dynamics.averaged]: their numerical average over a revolution;
- [`satdrag_jax.dynamics.laplace`][satdrag_jax.dynamics.laplace]: the asymptotic averages (1.16)-(1.19), (2.2)-(2.4), (3.2);
- [`satdrag_jax.dynamics.lift`][satdrag_jax.dynamics.lift]: the lift laws, constant or switched, (2.1) and (2.9);
- [`satdrag_jax.dynamics.kepler`][satdrag_jax.dynamics.kepler]: the unperturbed motion, (1.9)-(1.11);
- [`satdrag_jax.dynamics.attitude`][satdrag_jax.dynamics.attitude]: motion about the centre of mass, (4.1)-(4.14).

Pure functions of (independent variable, state, parameters): nothing here knows an
integrator, a scenario file or a unit other than the paper's.
"""
