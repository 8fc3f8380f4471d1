"""PNG figures of a replay or an analysis (matplotlib, Agg canvas, never pyplot)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavdob.captures import spectra
from mavdob.captures.analysis import AXES6, ESTIMATE_LABEL, ESTIMATE_UNIT, settled
from mavdob.captures.flights import Flight


def _figure(height: float, rows: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(rows, 1, sharex=True)


def write_replay_figures(res: dict, folder) -> list[Path]:
    """PNG figures of a replay result; returns their paths.  Needs matplotlib."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    name = Path(res.get("file", "")).name

    def save(fig, fname):
        path = folder / fname
        fig.savefig(path, dpi=110)
        paths.append(path)

    if res["kind"] == "autopilot":
        flights = [Flight(f["start_s"], f["end_s"], f["source"]) for f in res["flights"]]
        for obs, per_flight in res["_runs"].items():
            if not per_flight:
                continue
            fig, axs = _figure(12, 6)
            spec_fig, saxs = _figure(12, 6)
            for row, axis in enumerate(AXES6):
                group, j = ("position", row) if row < 3 else ("attitude", row - 3)
                ax, sax = axs[row], saxs[row]
                ax.set_ylabel(f"{ESTIMATE_LABEL[axis]}\n[{ESTIMATE_UNIT[axis]}]")
                sax.set_ylabel(f"PSD {ESTIMATE_LABEL[axis]}")
                runs = [(r.get(group), f) for r, f in zip(per_flight, flights) if r.get(group) is not None]
                if not runs:
                    ax.text(0.5, 0.5, "not estimated", transform=ax.transAxes, ha="center")
                    continue
                for run, fl in runs:
                    ax.axvspan(fl.start_s, fl.end_s, color="0.92", zorder=0)
                    ax.plot(run.t_s, run.estimate[:, j], lw=0.8, color="tab:red")
                e = res["estimates"][obs].get(axis, {})
                f, p, _ = spectra.averaged_spectrum([r.estimate[settled(r, fl), j] for r, fl in runs], 1.0 / runs[0][0].dt_s)
                if len(f) > 1:
                    sax.semilogy(f[1:], np.maximum(p[1:], 1e-300), lw=0.8)
                    for fk, pk in zip(e.get("dominant_hz", []), e.get("peak_psd", [])):
                        sax.plot(fk, pk, "v", color="tab:red")
                        sax.annotate(f"{fk:.3g} Hz", (fk, pk), textcoords="offset points", xytext=(3, 3), fontsize=7)
                    if e.get("nyquist_hz"):
                        sax.axvline(e["nyquist_hz"], color="0.5", ls="--", lw=0.8)
            axs[-1].set_xlabel("time [s, vehicle clock from capture start]")
            saxs[-1].set_xlabel("frequency [Hz]  (dashed: the slowest input's Nyquist)")
            fig.suptitle(f"{name}: disturbance estimates per flight (shaded), observer '{obs}'")
            spec_fig.suptitle(f"{name}: Welch PSD of the estimates averaged over the flights, observer '{obs}'")
            save(fig, f"estimate_{obs}.png")
            save(spec_fig, f"spectrum_{obs}.png")
        return paths

    recorded = res["_recorded"]
    for obs, rp in res["_replays"].items():
        if not len(rp.time_usec):
            continue
        t = (rp.time_usec - rp.time_usec[0]) * 1e-6
        fig, axs = _figure(9, 4)
        rec = np.array([recorded.get(int(u), np.full(4, np.nan)) for u in rp.time_usec])
        for j in range(4):
            axs[j].plot(t, rec[:, j], lw=1.6, color="tab:blue", label="recorded")
            axs[j].plot(t, rp.controls[:, j], lw=0.8, color="tab:red", label=f"replay '{obs}'")
            axs[j].set_ylabel(f"rotor {j + 1}\ncontrol")
        axs[0].legend(loc="upper right")
        axs[-1].set_xlabel("time [s from the first reply]")
        fig.suptitle(f"{name}: HIL_ACTUATOR_CONTROLS recorded vs replayed")
        save(fig, f"rotors_{obs}.png")
        fig, axs = _figure(12, 6)
        est = np.hstack([rp.f_hat, rp.tau_hat])
        for j, axis in enumerate(AXES6):
            axs[j].plot(t, est[:, j], lw=0.8, color="tab:red")
            axs[j].set_ylabel(f"{ESTIMATE_LABEL[axis]}\n[{ESTIMATE_UNIT[axis]}]")
        axs[-1].set_xlabel("time [s from the first reply]")
        fig.suptitle(f"disturbance estimates of the replay, observer '{obs}'")
        save(fig, f"estimate_{obs}.png")
    return paths
