"""Test configuration: float64 everywhere, as the library requires."""

import jax

jax.config.update("jax_enable_x64", True)
