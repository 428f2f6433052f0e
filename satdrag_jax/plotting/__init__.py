"""Figures (matplotlib, the ``plot`` extra). Nothing in the numerics imports this package.

- [`satdrag_jax.plotting.paper`][satdrag_jax.plotting.paper]: the paper's Figures 1 and 2 redrawn from the models;
- [`satdrag_jax.plotting.studies`][satdrag_jax.plotting.studies]: the lifetime distribution of a study;
- [`satdrag_jax.plotting.fit`][satdrag_jax.plotting.fit]: an observed decay against its fit;
- [`satdrag_jax.plotting.attitude`][satdrag_jax.plotting.attitude]: the phase plane of a rotation about the centre of mass.

Each function imports matplotlib when called, so importing the package costs nothing.
"""
