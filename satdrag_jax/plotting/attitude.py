"""The phase plane of a rotation about the centre of mass (matplotlib): section 4.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from ..dynamics import attitude as dyn
from ..propagators.attitude import REGIME_TEXT, TWO_PI, AttitudeRun


def plot_phase_plane(run: AttitudeRun, path) -> None:
    """Draw the phase plane ``(gamma, d gamma / d tau)`` of a run to a PNG file.

    The exact trajectory (one point per revolution) is drawn over the averaged one and over
    the averaged separatrices: the energy levels of (4.9) through its saddles, and the level
    of the start. Without a resonance the plane is ``(phi - phi0 - Omega tau, d phi / d tau -
    Omega)``, where the averaged motion is the origin. matplotlib is imported here only.

    Args:
        run: an [`AttitudeRun`][satdrag_jax.propagators.attitude.AttitudeRun].
        path: output file (PNG).

    Raises:
        ImportError: if matplotlib is not installed (the ``plot`` extra).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    st, ex, av, rep = run.setup, run.exact, run.averaged, run.report
    fig = Figure(figsize=(7.5, 5.0), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    if av is None:
        ax.plot(ex["phi"] - st.phi0 - st.omega_ref * ex["tau"], st.kappa * ex["z"], ".",
                ms=2.5, color="C0", label="exact (per revolution)")
        ax.plot([0.0], [0.0], "o", color="C1", label="averaged (uniform rotation)")
        ax.set_xlabel(r"$\varphi - \varphi_0 - \Omega\tau$ (rad)")
        ax.set_ylabel(r"$d\varphi/d\tau - \Omega$")
    else:
        args = av["args"]
        g_all = np.concatenate([ex["gamma"], av["gamma"]])
        v_all = np.concatenate([ex["dgamma"], av["dgamma"]])
        g_lo, g_hi = float(g_all.min()), float(g_all.max())
        vmax = max(float(np.abs(v_all).max()), 1e-12)
        centres = [st.sigma0 - r["x_rad"] for r in rep.get("stationary_regimes", []) if r["stable"]]
        if centres:
            # Show a whole period about the centre nearest the run: the separatrix loop.
            mid = 0.5 * (g_lo + g_hi)
            gc = min((c + TWO_PI * round((mid - c) / TWO_PI) for c in centres),
                     key=lambda c: abs(c - mid))
            g_lo, g_hi = min(g_lo, gc - math.pi), max(g_hi, gc + math.pi)
            u_c = float(dyn.phase_potential(jnp.asarray(st.sigma0 - gc), args))
            for r in rep["stationary_regimes"]:
                if not r["stable"]:
                    gs = st.sigma0 - r["x_rad"]
                    gs += TWO_PI * round((gc - gs) / TWO_PI)
                    for g in (gs - TWO_PI, gs, gs + TWO_PI):
                        du = float(dyn.phase_potential(jnp.asarray(st.sigma0 - g), args)) - u_c
                        if abs(g - gc) < 1.5 * math.pi and du > 0.0:
                            vmax = max(vmax, math.sqrt(2.0 * du))
        pad = max(0.3, 0.05 * (g_hi - g_lo))
        g_lo, g_hi = g_lo - pad, g_hi + pad
        vmax *= 1.3
        gg, vv = np.meshgrid(np.linspace(g_lo, g_hi, 600), np.linspace(-vmax, vmax, 400))
        energy = 0.5 * vv**2 + np.asarray(dyn.phase_potential(jnp.asarray(st.sigma0 - gg), args))
        e0 = 0.5 * (st.kappa * st.z0) ** 2 + float(dyn.phase_potential(
            jnp.asarray(st.sigma0 - st.gamma0), args))
        ax.contour(gg, vv, energy, levels=[e0], colors="0.6", linestyles="--", linewidths=0.8)
        saddles = False
        for reg in rep.get("stationary_regimes", []):
            # The regime repeats every 2 pi in gamma.
            g0 = st.sigma0 - reg["x_rad"]
            ks = np.arange(math.floor((g_lo - g0) / TWO_PI), math.ceil((g_hi - g0) / TWO_PI) + 1)
            for g in g0 + TWO_PI * ks:
                if not g_lo <= g <= g_hi:
                    continue
                if reg["stable"]:
                    ax.plot([g], [0.0], "o", color="C2", ms=5)
                else:
                    ax.plot([g], [0.0], "x", color="C3", ms=7)
                    saddles = True
                    level = float(dyn.phase_potential(jnp.asarray(st.sigma0 - g), args))
                    ax.contour(gg, vv, energy, levels=[level], colors="C3", linewidths=1.0)
        ax.plot(av["gamma"], av["dgamma"], "-", color="C1", lw=1.2, label="averaged (4.8)")
        ax.plot(ex["gamma"], ex["dgamma"], ".", color="C0", ms=2.5, label="exact (per revolution)")
        if saddles:
            ax.plot([], [], "-", color="C3", label="separatrix (averaged)")
        ax.plot([], [], "--", color="0.6", label="averaged level of the start")
        ax.set_xlim(g_lo, g_hi)
        ax.set_ylim(-vmax, vmax)
        ax.set_xlabel(r"$\gamma = \varphi - nM/s$ (rad)")
        ax.set_ylabel(r"$d\gamma/d\tau$")
    title = f"{st.name}: {REGIME_TEXT[rep['regime']]}"
    if st.resonant:
        title += f" (n = {st.n}, s = {st.s}, kappa = {st.kappa:g})"
    ax.set_title(title, fontsize=10)
    ax.axhline(0.0, color="0.85", lw=0.6, zorder=0)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, format="png")
