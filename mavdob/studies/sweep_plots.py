"""Figures of a sweep (needs matplotlib, the 'plot' extra): RMS distributions and a stability map.

- ``rms_distributions.png``: one panel per error channel, the distribution of its whole-run RMS
  over the flights that did not diverge, one box per observer (log scale: the observers differ by
  orders of magnitude);
- ``stability_map.png``: one panel per observer over the two ``map`` keys of the spec, each
  sample a dot coloured by its roll RMS (deg), a red cross where the flight diverged.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavdob.studies.sweep import RMS_KEYS, SweepSpec


def write_sweep_figures(spec: SweepSpec, table: dict, folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    flying = table["status"] != "diverged"
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    for ax, key in zip(axes.ravel(), RMS_KEYS):
        data = [table[key][(table["observer"] == obs) & flying] for obs in spec.observers]
        shown = [(obs, d) for obs, d in zip(spec.observers, data) if d.size]
        if shown:
            ax.boxplot([d for _, d in shown], whis=(5, 95), showfliers=True)
            ax.set_xticks(range(1, len(shown) + 1), [o for o, _ in shown], rotation=20)
            if all(np.all(d > 0) for _, d in shown):
                ax.set_yscale("log")
        ax.set_title(key.replace("rms_", "RMS e_").replace("_deg", " (deg)").replace("_m", " (m)"))
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"{spec.total} samples, whiskers 5-95 %, diverged flights left out")
    paths.append(folder / "rms_distributions.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    if spec.map_keys:
        kx = spec.map_keys[0]
        ky = spec.map_keys[1] if len(spec.map_keys) > 1 else None
        fig, axes = plt.subplots(1, len(spec.observers), figsize=(4.2 * len(spec.observers), 3.8),
                                 constrained_layout=True, squeeze=False)
        finite = table["rms_phi_deg"][flying]
        vmin, vmax = (float(np.min(finite)), float(np.max(finite))) if finite.size else (0.0, 1.0)
        norm = matplotlib.colors.LogNorm(max(vmin, 1e-6), max(vmax, 2e-6)) if vmin > 0 else None
        for ax, obs in zip(axes[0], spec.observers):
            mine = table["observer"] == obs
            x = table[kx]
            y = table[ky] if ky else np.zeros_like(x)
            ok, bad = mine & flying, mine & ~flying
            sc = ax.scatter(x[ok], y[ok], c=table["rms_phi_deg"][ok], s=14, cmap="viridis", norm=norm)
            ax.scatter(x[bad], y[bad], marker="x", color="red", s=18, label="diverged")
            ax.set_title(f"{obs}: {100 * bad.sum() / max(mine.sum(), 1):.0f} % diverged")
            ax.set_xlabel(kx)
            if ky:
                ax.set_ylabel(ky)
        fig.colorbar(sc, ax=axes[0].tolist(), label="RMS e_phi (deg)")
        paths.append(folder / "stability_map.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths
