"""Cutting runs into short windows for multiple shooting.

Gradients through 20 s of a period-doubled, impacting response are useless (the loss is
fractal in the parameters), so each run is cut into short windows, each started from the
measured positions at its first sample, with the two unmeasured rates as per-window
nuisance parameters, and driven by the recorded ram trace. Windows are resampled onto one
common grid so all of them vmap together, whatever each run's own sample rate.
"""

import dataclasses

import numpy as np

from pantojax import Dataset, InputError

from ._ram import fit_ram, time_gaps
from ._threads import thread_map

_RAM_CACHE: dict = {}


def run_ram(run, mode: str):
    """The run's smoothed ram (`fit._ram.fit_ram`), cached per run object and mode: the fit
    and the diagnosis cut the same runs several times."""
    key = (id(run), mode)
    hit = _RAM_CACHE.get(key)
    if hit is not None and hit[0] is run:
        return hit[1]
    hint = run.actual_frequency_hz or run.frequency_hz
    out = fit_ram(run.t_s, run.channel("ram_m"), hint, mode=mode)
    if len(_RAM_CACHE) > 256:
        _RAM_CACHE.clear()
    _RAM_CACHE[key] = (run, out)
    return out


@dataclasses.dataclass(frozen=True)
class WindowSet:
    """Windows of several runs, stacked (K windows, n samples, C channels)."""

    t: np.ndarray  # (K, n) absolute times, s
    ram: np.ndarray  # (K, n) ram displacement, m
    target: np.ndarray  # (K, C, n) measured channels (NaN -> 0 where mask is 0)
    mask: np.ndarray  # (K, C, n) 1 where a sample exists
    pos0: np.ndarray  # (K, 2) frame_m, head_rel_m at the window start
    rate0: np.ndarray  # (K, 2) first guess of their rates, m/s
    run: np.ndarray  # (K,) index into run_ids
    run_ids: tuple[str, ...]
    channels: tuple[str, ...]
    # per run (run_ids order): the ram smoother that made `ram` (fit._ram.RamFit), or ()
    ram_fits: tuple = ()
    # (K, n) the smoothed ram's rate, m/s, for a cubic Hermite drive through exact slopes;
    # None: the recorded ram as it is (backward-difference Hermite, `pantojax.trace`)
    ram_rate: np.ndarray | None = None
    # (K, n, n) a linear map applied to every window's model response channels before they
    # are compared with the data (the recorder's filter as the data saw it,
    # `fit.diagnose.recorder.through_recorder`); None: the model as it is
    response_filter: np.ndarray | None = None

    @property
    def n_windows(self) -> int:
        return self.t.shape[0]


def _local_rate(t, x, i, half=4):
    """Slope of a local quadratic fit around sample i (finite samples only)."""
    lo, hi = max(0, i - half), min(len(t), i + half + 1)
    tt, xx = t[lo:hi] - t[i], x[lo:hi]
    ok = np.isfinite(xx)
    if ok.sum() < 3:
        return 0.0
    c = np.polyfit(tt[ok], xx[ok], 2)
    return float(c[1])


def _on_grid(t, x, tw):
    """x (with NaN where a sample is missing) interpolated onto the times tw, and a mask: a
    grid time counts only if its nearest recorded sample exists and the two recorded samples
    it is interpolated between are neighbours (no missing sample between them), so that no
    value is made up across a gap."""
    ok = np.isfinite(x)
    if not ok.any():
        return np.zeros_like(tw), np.zeros_like(tw)
    v = np.interp(tw, t[ok], x[ok])
    j = np.clip(np.searchsorted(t, tw), 1, len(t) - 1)
    near = np.where(np.abs(t[j - 1] - tw) <= np.abs(t[j] - tw), j - 1, j)
    # bracketing finite samples, as indices into t
    idx = np.flatnonzero(ok)
    k = np.clip(np.searchsorted(t[idx], tw), 1, max(len(idx) - 1, 1))
    lo, hi = idx[k - 1], idx[np.minimum(k, len(idx) - 1)]
    # on a recorded sample (to rounding), interpolation returns that sample itself
    tol = 1e-6 * float(np.median(np.diff(t)))
    on_sample = np.abs(t[near] - tw) <= tol
    inside = (tw >= t[0] - tol) & (tw <= t[-1] + tol)  # no value held beyond the record
    m = ok[near] & ((hi - lo <= 1) | on_sample) & inside
    return v, m.astype(float)


def snapped_samples(length_s: float, rate_hz: float) -> int:
    """Samples in a window of `length_s` on a `rate_hz` grid: the length snaps to the
    nearest whole number of grid steps, (n - 1) / rate_hz."""
    return max(int(round(length_s * rate_hz)), 1) + 1


def clear_start(t, gaps, s, span, earliest, latest):
    """A window start near s whose window [start, start + span] spans no gap of the record
    (`gaps`: indices k of the steps t[k] -> t[k + 1] that are gaps): s itself when its
    window is clear, else the earliest clear start after s up to `latest`, else the latest
    one before s down to `earliest`; None when no stretch between gaps holds a window."""
    if not len(gaps):
        return s
    lo, hi = t[gaps], t[gaps + 1]

    def hit(a):
        k = np.flatnonzero((a < hi) & (a + span > lo))
        return int(k[0]) if k.size else None

    a = s
    while (k := hit(a)) is not None and a <= latest:
        a = float(hi[k])  # the first sample after the gap
    if a <= latest and hit(a) is None:
        return a
    a = s
    while (k := hit(a)) is not None and a >= earliest:
        a = float(lo[k]) - span  # the window ending on the last sample before the gap
    return a if a >= earliest and hit(a) is None else None


def _start_sample(t, both, s, latest):
    """The first sample at or after s with both positions measured, or else
    the last one before s; None when no sample up to `latest` has both."""
    i = int(np.searchsorted(t, s))
    ok = np.flatnonzero(both[i:] & (t[i:] <= latest))
    if ok.size:
        return i + int(ok[0])
    ok = np.flatnonzero(both[:i] & (t[:i] <= latest))
    return int(ok[-1]) if ok.size else None


def cut_windows(
    dataset: Dataset,
    run_ids,
    *,
    channels,
    length_s: float,
    per_run: int,
    skip_s: float,
    rate_hz: float | None = None,
    ram_smoothing: str = "none",
) -> WindowSet:
    """Cut `per_run` evenly spaced windows of `length_s` from each run after `skip_s`; the
    model is driven by each run's ram smoothed as `ram_smoothing` says (`fit._ram`).

    The length snaps to a whole number of grid steps (`snapped_samples`); each window starts
    on the first sample at or after its nominal start with both positions measured, or on
    the last such sample before it where the run's end (or timestamp jitter) leaves no room.
    No window spans a gap of the record (`fit._ram.time_gaps`: samples the recorder
    dropped, where the drive is not known): one that would is moved to the stretch after
    the gap (or, at the run's end, before it).

    Raises:
        InputError: a run too short for its windows, or with no usable start sample.
    """
    runs = [dataset.run(r) for r in run_ids]
    if rate_hz is None:
        rate_hz = float(min(r.sample_rate_hz for r in runs))
    where = str(dataset.root or dataset.name)
    for run in runs:
        if run.t_s[-1] - run.t_s[0] < skip_s + length_s:
            raise InputError(
                f"run {run.id!r} lasts {run.t_s[-1] - run.t_s[0]:.3g} s: too short for windows of"
                f" {length_s:g} s after skipping {skip_s:g} s (fit.windows)",
                where=where,
            )
    n = snapped_samples(length_s, rate_hz)
    grid = np.arange(n) / rate_hz
    span = grid[-1]  # the window length snapped to the grid
    out = {k: [] for k in ("t", "ram", "ram_rate", "target", "mask", "pos0", "rate0", "run")}
    # the runs' ram fits are independent least-squares problems whose LAPACK calls release
    # the GIL: a thread per core (the same fits, in any order)
    ram_fits = thread_map(lambda r: run_ram(r, ram_smoothing), runs)
    for ri, run in enumerate(runs):
        t = run.t_s
        rf = ram_fits[ri]
        # half a sample of slack: timestamp jitter must not push the last window out
        slack = 0.5 / run.sample_rate_hz
        t_end = t[-1] - span
        starts = np.linspace(t[0] + skip_s, t_end, per_run) if per_run > 1 else [t[0] + skip_s]
        fr, hr = run.channel("frame_m"), run.channel("head_rel_m")
        both = np.isfinite(fr) & np.isfinite(hr)
        gaps = time_gaps(t)
        for s in starts:
            s0, s = s, clear_start(t, gaps, s, span, t[0] + skip_s, t_end)
            if s is None:
                raise InputError(
                    f"run {run.id!r}: its record has {len(gaps)} gap(s) in t_s (the first"
                    f" from t = {t[gaps[0]]:.4g} s to {t[gaps[0] + 1]:.4g} s) and no stretch"
                    f" between them holds a window of {span:g} s after skip_s = {skip_s:g} s"
                    f" (near t = {s0:.3g} s); shorten fit.windows.length_s or leave the run out",
                    where=where,
                )
            i = _start_sample(t, both, s, t_end + slack)
            if i is None:
                raise InputError(
                    f"run {run.id!r}: no sample with both frame_m and head_rel_m between"
                    f" t = {s:.3f} s and {t_end:.3f} s to start a window of {span:g} s",
                    where=where,
                )
            tw = t[i] + grid
            out["t"].append(tw)
            if rf.method == "none":
                out["ram"].append(np.interp(tw, t, rf.smoothed))
            else:
                v, vd = rf.at(tw)
                out["ram"].append(v)
                out["ram_rate"].append(vd)
            tg, mk = [], []
            for c in channels:
                v, m = _on_grid(t, run.channel(c), tw)
                tg.append(np.where(m > 0, v, 0.0))
                mk.append(m)
            out["target"].append(tg)
            out["mask"].append(mk)
            out["pos0"].append([fr[i], hr[i]])
            out["rate0"].append([_local_rate(t, fr, i), _local_rate(t, hr, i)])
            out["run"].append(ri)
    return WindowSet(
        t=np.asarray(out["t"]),
        ram=np.asarray(out["ram"]),
        target=np.asarray(out["target"]),
        mask=np.asarray(out["mask"]),
        pos0=np.asarray(out["pos0"]),
        rate0=np.asarray(out["rate0"]),
        run=np.asarray(out["run"]),
        run_ids=tuple(run_ids),
        channels=tuple(channels),
        ram_fits=tuple(ram_fits),
        ram_rate=np.asarray(out["ram_rate"]) if out["ram_rate"] else None,
    )
