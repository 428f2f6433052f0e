"""Per-trajectory status codes, shared by every propagator and reported in every Result.

Inside ``jax.jit`` a trajectory that cannot go on is not an exception: it ends with one of
these codes, and its fields are NaN where they have no meaning.
"""

RUNNING = -1
"""Still integrating (inside a propagator's loop only)."""
STOPPED = 0
"""A stop condition of the scenario was reached (``stop.e``, ``stop.perigee_altitude_km``,
``stop.days``).
"""
REENTERED = 1
"""The perigee fell below the Earth's surface before any stop."""
STEP_LIMIT = 2
"""``solver.max_revolutions`` (or the averaged solver's step limit) ran out before a stop."""
INVALID = 3
"""Inadmissible parameters, or the state left the admissible region (``e >= 1``, non-finite)."""
PENDING = -2
"""Inside the exact propagator only: the pass just tried crosses a stop and is redone with the
stop located.
"""

STATUS_NAMES = {STOPPED: "stopped", REENTERED: "reentered", STEP_LIMIT: "step_limit",
                INVALID: "invalid"}
"""The reported codes and their names."""
STATUS_CODES = {name: code for code, name in STATUS_NAMES.items()}
"""The names and their codes."""
