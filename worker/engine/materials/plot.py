"""Fig.-4-style plots: measured (black) vs simulated (red) force-strain curves, and the material table.

Matplotlib with the Agg backend (no display); one PNG per fit. Tension and compression get their own
panel because the bar's forces (N) and the cylinder's (hundreds of N) differ by orders of magnitude.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    # Here, not at the top: pyplot needs the Agg backend chosen first, and only renders pay its 0.4 s import.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fit(problem, result, path: str | Path) -> None:
    """Write the measured-vs-simulated force-strain PNG of a fit (and field agreement if any)."""
    plt = _pyplot()
    tests = [t for t in ("compression", "tension") if any(o.curve.test == t for o in problem.curves)]
    panels = len(tests) + (1 if problem.fields else 0)
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 4.2), squeeze=False)
    e, nu = result.youngs_modulus_pa, result.poisson_ratio
    for ax, test in zip(axes[0], tests, strict=False):
        for index, o in enumerate(o for o in problem.curves if o.curve.test == test):
            sweep = o.experiment.sweep(nu)
            ax.plot(
                o.strain * 100,
                o.force_n,
                "o",
                ms=3,
                color="black",
                mfc="none",
                label="measured" if index == 0 else None,
            )
            extreme = o.strain[np.argmax(np.abs(o.strain))]
            grid = np.linspace(0.0, extreme, 200)
            ax.plot(
                grid * 100,
                e * sweep.force_per_pa_at(grid),
                "-",
                color="red",
                lw=1.6,
                label="simulated (FEM)" if index == 0 else None,
            )
            inside = np.abs(sweep.strains) <= abs(extreme) + 1e-12
            ax.plot(sweep.strains[inside] * 100, e * sweep.force_per_pa[inside], ".", color="red", ms=4)
        spec = next(o.experiment.specimen for o in problem.curves if o.curve.test == test)
        ax.set_title(f"{test}: {spec.describe()}", fontsize=10)
        ax.set_xlabel("strain (%)")
        ax.set_ylabel("force (N)")
        ax.axhline(0, color="0.8", lw=0.8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    if problem.fields:
        ax = axes[0][-1]
        for o in problem.fields:
            sim = problem.field_displacements(o, e, nu)
            ax.plot(o.measured_mm.ravel(), sim.ravel(), ".", ms=3, label=o.field.label)
        lim = max(float(np.max(np.abs(o.measured_mm))) for o in problem.fields)
        ax.plot([-lim, lim], [-lim, lim], "-", color="0.6", lw=0.8)
        ax.set_xlabel("measured displacement component (mm)")
        ax.set_ylabel("simulated (mm)")
        ax.set_title("displacement fields", fontsize=10)
        ax.legend(fontsize=7)
    fig.suptitle(
        f"neo-Hookean fit: E = {e / 1e3:.1f} kPa, nu = {nu:.3f} ({result.poisson_ratio_source})\n"
        f"RMS relative residual {100 * result.rms_residual:.1f} %",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_table(
    fractions: np.ndarray,
    moduli_pa: np.ndarray,
    path: str | Path,
    required_pa: float | None = None,
    recommended: float | None = None,
) -> None:
    """E over plasticizer fraction (log scale), with the recommended fraction for a required E."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 4.0))
    order = np.argsort(fractions)
    ax.semilogy(fractions[order], moduli_pa[order] / 1e3, "o-", color="black", label="fitted samples")
    if required_pa is not None and recommended is not None:
        ax.axhline(required_pa / 1e3, color="red", lw=0.8)
        ax.plot([recommended], [required_pa / 1e3], "s", color="red", label=f"recommended {recommended:.3f}")
    ax.set_xlabel("plasticizer fraction")
    ax.set_ylabel("Young's modulus (kPa)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
