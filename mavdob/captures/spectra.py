"""Spectra of the disturbance estimates, and the peaks in them that mean something.

The PSD is Welch's (scipy.signal.welch: Hann window, mean removed, :data:`NPERSEG` samples per
segment), averaged over the flights (each flight is its own record: the ground between flights is
not signal).  A *dominant* frequency is a local maximum that

- is not in the first :data:`SKIP_BINS` bins: bin 0 is the mean and bin 1 (one resolution step,
  fs/nperseg) holds whatever drifts over a segment; a "peak" there is the window, not a tone;
- stands :data:`MIN_SNR_DB` above the noise floor (the median PSD over the usable band);
- has a prominence (scipy.signal.find_peaks, on the PSD in dB) of :data:`MIN_PROMINENCE_DB`;
- lies below the Nyquist frequency of the slowest stream the estimate was computed from (the grid
  may be faster than a stream interpolated onto it, and nothing above that stream's Nyquist is real).

Each summary carries ``resolution_hz`` and ``nyquist_hz`` beside ``dominant_hz``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

NPERSEG = 256
SKIP_BINS = 2
MIN_SNR_DB = 10.0
MIN_PROMINENCE_DB = 6.0
N_PEAKS = 3


def spectrum(x: np.ndarray, fs_hz: float, nperseg: int = NPERSEG) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD (Welch, Hann window, mean removed) of a uniformly sampled signal."""
    from scipy.signal import welch

    return welch(np.asarray(x, dtype=float), fs=fs_hz, nperseg=min(nperseg, len(x)), detrend="constant")


def averaged_spectrum(records: Sequence[np.ndarray], fs_hz: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Welch PSD averaged over records (flights), weighted by their length; (f, p, nperseg).

    nperseg is NPERSEG, or the longest record if shorter; records shorter than it are left out.
    """
    records = [np.asarray(r, dtype=float) for r in records if len(r) >= 8]
    if not records:
        return np.empty(0), np.empty(0), 0
    nperseg = min(NPERSEG, max(len(r) for r in records))
    f, total, weight = None, None, 0
    for r in records:
        if len(r) < nperseg:
            continue
        f, p = spectrum(r, fs_hz, nperseg)
        total = p * len(r) if total is None else total + p * len(r)
        weight += len(r)
    return f, total / weight, nperseg


def dominant_peaks(f: np.ndarray, p: np.ndarray, nyquist_hz: float, n: int = N_PEAKS) -> list[dict]:
    """Up to n peaks by height, each {"hz", "psd", "snr_db", "prominence_db"}; see the module rules."""
    from scipy.signal import find_peaks

    band = (np.arange(len(f)) >= SKIP_BINS) & (f < nyquist_hz) & (p > 0)
    if band.sum() < 3:
        return []
    idx = np.flatnonzero(band)
    db = 10.0 * np.log10(p[idx])
    floor_db = float(np.median(db))
    found, props = find_peaks(db, prominence=MIN_PROMINENCE_DB)
    peaks = []
    for k, prom in zip(found, props["prominences"]):
        snr = db[k] - floor_db
        if snr >= MIN_SNR_DB:
            i = idx[k]
            peaks.append({"hz": float(f[i]), "psd": float(p[i]), "snr_db": float(snr), "prominence_db": float(prom)})
    peaks.sort(key=lambda d: -d["psd"])
    return peaks[:n]


def summary(records: Sequence[np.ndarray], fs_hz: float, nyquist_hz: float) -> dict:
    """{"dominant_hz", "peak_psd", "peak_snr_db", "resolution_hz", "nyquist_hz", "nperseg"} of the records."""
    f, p, nperseg = averaged_spectrum(records, fs_hz)
    nyq = min(nyquist_hz, 0.5 * fs_hz)
    out = {"dominant_hz": [], "peak_psd": [], "peak_snr_db": [], "nyquist_hz": nyq,
           "resolution_hz": fs_hz / nperseg if nperseg else None, "nperseg": nperseg}
    if nperseg:
        for pk in dominant_peaks(f, p, nyq):
            out["dominant_hz"].append(pk["hz"])
            out["peak_psd"].append(pk["psd"])
            out["peak_snr_db"].append(pk["snr_db"])
    return out
