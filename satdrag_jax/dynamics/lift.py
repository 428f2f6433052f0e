"""The lift laws: a constant lift coefficient, or the switched controls (2.1) and (2.9).

(2.1) ``"perigee-raise"``: ``Cy = -C1`` for ``0 < theta < pi`` and ``+C1`` for
``pi < theta < 2 pi``, which raises the perigee; (2.9) ``"perigee-lower"``: the opposite
signs. The switches fall at perigee and apogee, so every propagator integrates a revolution
in two halves, each with a constant coefficient.
"""

from __future__ import annotations

CONTROLS = ("none", "perigee-raise", "perigee-lower")
"""Lift laws by the scenario's ``vehicle.control``."""


def lift_coefficient(control: str, cy, c1, after_perigee: bool):
    """The lift coefficient on one half-revolution (nondimensional).

    Args:
        control: one of [`CONTROLS`][satdrag_jax.dynamics.lift.CONTROLS] (static).
        cy: the constant coefficient, used when ``control == "none"``.
        c1: the bound of the switched laws, ``C1 >= 0``.
        after_perigee: ``True`` for ``0 < theta < pi``, ``False`` for ``pi < theta < 2 pi``.

    Returns:
        ``cy``, or ``+-c1`` as (2.1) or (2.9) prescribe.
    """
    if control == "none":
        return cy
    sign = -1.0 if after_perigee else 1.0
    if control == "perigee-lower":
        sign = -sign
    return sign * c1


def lift_pair(control: str, cy, c1):
    """``(Cy before perigee, Cy after perigee)``: for (2.1) ``(+C1, -C1)``, for (2.9)
    ``(-C1, +C1)``, else ``(cy, cy)``."""
    return (lift_coefficient(control, cy, c1, after_perigee=False),
            lift_coefficient(control, cy, c1, after_perigee=True))
