"""Plausibility of a dataset against the config and the fit section, checked at the edge.

A dataset can load cleanly and still be wrong for this fit: a nominal frequency its samples
cannot carry, a sensor that recorded nothing, a ram beyond the rig's stroke, a height the
linkage cannot reach, windows whose sample rate or length make no sense. Each is one
`InputError` naming the run, channel or key, the value and the range expected, before any
work starts. A dataset height that differs from the config's is a warning saying which one
the fit uses.
"""

import numpy as np

from pantojax import RAM_STROKE_M, InputError, height_range, uplift

from ._ram import time_gaps
from ._windows import snapped_samples

DEAD_PTP_M = 1e-9  # a channel whose samples span less than this is constant (dead sensor)
MIN_WINDOW_SAMPLES = 8
MIN_CHANNEL_SAMPLES = MIN_WINDOW_SAMPLES  # a channel with fewer fills no window
MAX_WINDOWS = 5000
# samples in one window: every window's solve, Jacobian and residual are held at once, so
# a recorder's rate of 100 kHz or more (50 000 samples and more in 0.5 s) would run out of
# memory; 0.5 s at 20 kHz (10 001) fits in about three minutes on a 2-core machine
MAX_WINDOW_SAMPLES = 20000


def _where(ds) -> str:
    return str(ds.root / "manifest.yaml") if ds.root is not None else ds.name


def check_height(cfg, ds, warn) -> None:
    """The dataset's operating height must be one the linkage reaches and the frame holds;
    a height different from the config's is used, with a warning."""
    h = float(ds.operating_height_m)
    lo, hi = height_range(cfg.model.frame)
    if not lo < h < hi:
        raise InputError(
            f"operating_height_m = {h:g} m is a height the linkage cannot reach (reachable:"
            f" {lo:.3f} < y_c < {hi:.3f} m)",
            where=_where(ds),
        )
    F = float(uplift(cfg.model, h))
    if not F > 0:
        raise InputError(
            f"operating_height_m = {h:g} m: the static uplift there is {F:.1f} N, so the frame"
            " cannot hold itself up at that height",
            where=_where(ds),
        )
    if abs(h - cfg.height_m) > 1e-9:
        warn(
            f"warning: the dataset was taken at {h:g} m but the config's operating.height is"
            f" {cfg.height_m:g} m; the fit uses the dataset's {h:g} m (PRETEN stays as"
            f" calibrated at {cfg.height_m:g} m)"
        )


def check_runs(spec, ds) -> None:
    """Nominal frequency against the sampling rate, the ram within its stroke, no dead or
    constant channel among the ram and the fitted channels."""
    for r in ds.runs:
        where = str(r.file) if r.file is not None else _where(ds)
        fs = r.sample_rate_hz
        if not r.frequency_hz < fs / 2:
            hint = ""
            if fs <= 50.0 and r.frequency_hz < 1000.0 * fs / 2:
                # steps of 20 ms or more between samples of a vibration test (a recorder
                # at 50 kHz or less that wrote milliseconds; the format wants seconds)
                hint = (
                    f"; t_s steps by {1.0 / fs:g} between samples: if it is in milliseconds,"
                    " divide it by 1000 (t_s is in seconds)"
                )
            raise InputError(
                f"run {r.id!r}: frequency_hz = {r.frequency_hz:g} Hz is at or above the Nyquist"
                f" frequency of its samples ({fs:g} Hz sampling: expected below {fs / 2:g} Hz)"
                + hint,
                where=where,
            )
        for c in ("ram_m", *spec.channels):
            if c not in r.channels:
                raise InputError(
                    f"run {r.id!r} has no channel {c!r}"
                    f" ({'the drive' if c == 'ram_m' else 'asked for by fit.channels'});"
                    f" this run has {', '.join(r.channels)}",
                    where=where,
                )
            x = r.channel(c)
            x = x[np.isfinite(x)]
            if x.size < MIN_CHANNEL_SAMPLES:
                got = (
                    "no samples (every cell empty or NaN)"
                    if x.size == 0
                    else f"only {x.size} samples, fewer than the {MIN_CHANNEL_SAMPLES} a fit needs"
                    if x.size == r.n_samples
                    else f"only {x.size} of {r.n_samples} samples (the rest empty or NaN)"
                )
                raise InputError(
                    f"run {r.id!r}: channel {c} has {got}; it is"
                    f" {'the drive' if c == 'ram_m' else 'fitted (fit.channels)'}",
                    where=where,
                )
            if float(np.ptp(x)) < DEAD_PTP_M:
                raise InputError(
                    f"run {r.id!r}: channel {c} is constant ({float(x[0]):g} m throughout): a"
                    " dead sensor or a ram that did not move",
                    where=where,
                )
        ram = np.abs(r.channel("ram_m"))
        peak = float(np.nanmax(ram))
        if peak > RAM_STROKE_M:
            i = int(np.nanargmax(ram))
            raise InputError(
                f"run {r.id!r}: ram_m reaches {peak:.3g} m at t_s = {r.t_s[i]:g} s (sample"
                f" {i + 1}), beyond the rig's ram stroke (|ram_m| <= {RAM_STROKE_M:g} m)",
                where=where,
            )


def check_windows(spec, ds, cfg_path: str) -> None:
    """The window grid's rate and the window length against the data."""
    rates = [r.sample_rate_hz for r in ds.runs]
    rate = spec.rate_hz or float(min(rates))
    f_max = max(r.frequency_hz for r in ds.runs)
    key = "fit.windows.rate_hz" if spec.rate_hz else "the dataset's sample rate"
    if spec.rate_hz is not None and not spec.rate_hz <= max(rates) * (1 + 1e-9):
        raise InputError(
            f"fit.windows.rate_hz = {spec.rate_hz:g} Hz exceeds the dataset's sample rate"
            f" ({max(rates):g} Hz); expected at most that (windows would invent samples)",
            where=cfg_path,
        )
    if not rate > 2 * f_max:
        raise InputError(
            f"{key} = {rate:g} Hz cannot carry the {f_max:g} Hz run (expected above twice its"
            f" frequency, {2 * f_max:g} Hz)",
            where=cfg_path,
        )
    shortest = min(ds.runs, key=lambda r: r.duration_s)
    if spec.skip_s + spec.window_s > shortest.duration_s:
        raise InputError(
            f"run {shortest.id!r} ({shortest.duration_s:.3g} s long) is too short for windows"
            f" of fit.windows.length_s = {spec.window_s:g} s after skip_s = {spec.skip_s:g} s;"
            f" expected length_s + skip_s <= {shortest.duration_s:.3g} s",
            where=cfg_path,
        )
    n = snapped_samples(spec.window_s, rate)
    if n < MIN_WINDOW_SAMPLES:
        raise InputError(
            f"fit.windows.length_s = {spec.window_s:g} s holds {n} samples at {rate:g} Hz;"
            f" expected at least {MIN_WINDOW_SAMPLES} (length_s >="
            f" {(MIN_WINDOW_SAMPLES - 1) / rate:.3g} s, or raise fit.windows.rate_hz)",
            where=cfg_path,
        )
    if n > MAX_WINDOW_SAMPLES:
        suggest = MAX_WINDOW_SAMPLES / spec.window_s / 2
        raise InputError(
            f"fit.windows.length_s = {spec.window_s:g} s holds {n} samples at {key} of"
            f" {rate:g} Hz; expected at most {MAX_WINDOW_SAMPLES} (set fit.windows.rate_hz"
            f" lower, e.g. {_round_rate(suggest, 2 * f_max):g} Hz, to read the windows on a"
            " coarser grid, or shorten the windows)",
            where=cfg_path,
        )
    if spec.windows_per_run * len(ds.runs) > MAX_WINDOWS:
        raise InputError(
            f"fit.windows.per_run = {spec.windows_per_run} gives"
            f" {spec.windows_per_run * len(ds.runs)} windows over {len(ds.runs)} runs; expected"
            f" at most {MAX_WINDOWS} in all",
            where=cfg_path,
        )


def _round_rate(at_most: float, above: float) -> float:
    """A round grid rate (1, 2 or 5 times a power of ten) at most `at_most`, and above
    `above` where one is."""

    best = None
    for e in range(0, 7):
        for m in (1, 2, 5):
            r = m * 10.0**e
            if r <= at_most and (best is None or r > best):
                best = r
    return best if best is not None and best > above else at_most


# a stated frequency this far (as a ratio) from the ram spectrum's peak is not the run's
FREQUENCY_RATIO = 1.25


def _longest_segment(t) -> slice:
    """The longest stretch of a record without a gap (a step over 1.5 x the median step):
    interpolated across a dropped stretch, a record shows the straight line drawn over it,
    not its motion (a 6 Hz run with 2 s dropped peaked at 0.53 Hz)."""
    dt = np.diff(t)
    cuts = np.flatnonzero(dt > 1.5 * float(np.median(dt))) + 1
    edges = np.concatenate([[0], cuts, [t.size]])
    k = int(np.argmax(np.diff(edges)))
    return slice(int(edges[k]), int(edges[k + 1]))


def ram_peak_hz(run) -> float:
    """The recorded ram's spectral peak, Hz: over the whole band above 2 / duration (slow
    drift left out), on a uniform grid at the median step, mean and trend removed, Hann
    taper, zero-padded eightfold; on the record's longest stretch without a gap."""
    seg = _longest_segment(run.t_s)
    t, x = run.t_s[seg], run.channel("ram_m")[seg]
    if t.size < 4:
        return float("nan")
    rate = 1.0 / float(np.median(np.diff(t)))
    grid = t[0] + np.arange(int((t[-1] - t[0]) * rate) + 1) / rate
    y = np.interp(grid, t, x)
    y = y - np.polyval(np.polyfit(grid - grid[0], y, 1), grid - grid[0])
    X = np.abs(np.fft.rfft(y * np.hanning(y.size), 8 * y.size))
    f = np.fft.rfftfreq(8 * y.size, 1.0 / rate)
    sel = f >= _floor_hz(t)
    return float(f[sel][np.argmax(X[sel])]) if sel.any() else float("nan")


def _floor_hz(t) -> float:
    return 2.0 / max(float(t[-1] - t[0]), 1e-12)


def peak_floor_hz(run) -> float:
    """The lowest frequency `ram_peak_hz` looks at: two cycles in the record's longest
    stretch without a gap."""
    return _floor_hz(run.t_s[_longest_segment(run.t_s)])


def check_frequencies(ds, warn) -> None:
    """A run's stated frequency (frequency_hz, and actual_frequency_hz when given) far from
    its ram's spectral peak is a warning: the fit and the diagnosis take the stated
    frequency as the excitation's (the ram's smoothing searches near it, the diagnosis's
    harmonics are of it, the split is by frequency_hz), so a typo or a mislabelled run
    would silently mislead them. A chirp or multi-sine run may warn too; then the stated
    frequency is what the run was labelled with, and the warning says what its ram shows.
    A record of fewer than about two cycles cannot show its own frequency: the spectrum is
    searched above two cycles a record, so a peak near that floor may be the edge of a
    lower one, and a stated frequency below such a peak is not judged."""
    for r in ds.runs:
        peak = ram_peak_hz(r)
        if not np.isfinite(peak) or peak <= 0:
            continue
        at_floor = peak < FREQUENCY_RATIO * peak_floor_hz(r)
        for key, f in (("frequency_hz", r.frequency_hz),
                       ("actual_frequency_hz", r.actual_frequency_hz)):
            if f is None or (at_floor and f < peak):
                continue
            if not 1 / FREQUENCY_RATIO < peak / f < FREQUENCY_RATIO:
                warn(
                    f"warning: run {r.id!r}: its ram's spectrum peaks at {peak:.4g} Hz, far"
                    f" from its {key} = {f:g} Hz in the manifest; the fit takes the stated"
                    " frequency as the excitation's: check the manifest"
                )


# A sample further from the middle of a channel's 0.5-99.5 percentile range than this many
# half-ranges is a spike (a recorder glitch), not motion: a sinusoid reaches 1, sensor noise
# alone (99.5 percentile at 2.6 sigma) about 2.
SPIKE_HALF_RANGES = 5.0
# A channel holding exactly its largest (or smallest) value in at least this share of its
# samples, and in more of them than lie within 5 % of its range below (above) it, is flat-
# topped: clipped by the recorder or the sensor. A quantised sinusoid holds its top level in
# about sqrt(2 q / A) / pi of its samples (1.2 % at most in the shipped datasets), fewer than
# the levels just below it; a staircase of fewer than CLIPPED_MIN_LEVELS values (a signal of
# a few quantisation steps) is not judged.
CLIPPED_SHARE = 0.02
CLIPPED_MIN_LEVELS = 32


def spikes(x) -> np.ndarray:
    """Indices of the spikes in a channel's finite samples (`SPIKE_HALF_RANGES`)."""
    ok = np.flatnonzero(np.isfinite(x))
    if ok.size < MIN_CHANNEL_SAMPLES:
        return ok[:0]
    lo, hi = np.percentile(x[ok], [0.5, 99.5])
    half = 0.5 * (hi - lo)
    if not half > 0:
        return ok[:0]
    return ok[np.abs(x[ok] - 0.5 * (lo + hi)) > SPIKE_HALF_RANGES * half]


def clipped(x) -> tuple[str, float, float] | None:
    """('largest' or 'smallest', the value, the share of samples at it) for a flat-topped
    channel (`CLIPPED_SHARE`), else None."""
    y = x[np.isfinite(x)]
    span = float(np.ptp(y)) if y.size else 0.0
    if not span > 0 or np.unique(y).size < CLIPPED_MIN_LEVELS:
        return None
    for sign, side in ((1.0, "largest"), (-1.0, "smallest")):
        z = sign * y
        top = float(z.max())
        at = z >= top - 1e-9 * span
        near = (z >= top - 0.05 * span) & ~at
        if at.mean() >= CLIPPED_SHARE and at.sum() > near.sum():
            return side, sign * top, float(at.mean())
    return None


# A ram whose mean lies further from zero than this share of its half-range of motion was
# not zeroed at rest: a ram oscillates about its rest position (at most 0.13 of the half-
# range in the shipped datasets and rigsim's variants, on a record of 1.6 cycles).
RAM_OFFSET_HALF_RANGES = 0.5


def ram_offset(x) -> tuple[float, float] | None:
    """(the ram's mean, its half-range) when the mean is off zero by more than
    `RAM_OFFSET_HALF_RANGES` half-ranges (0.5-99.5 percentiles), else None."""
    y = x[np.isfinite(x)]
    lo, hi = np.percentile(y, [0.5, 99.5])
    half, mean = 0.5 * float(hi - lo), float(np.mean(y))
    return (mean, half) if abs(mean) > RAM_OFFSET_HALF_RANGES * half else None


def check_artefacts(spec, ds, warn) -> None:
    """Recorder artefacts the fit does not handle, as warnings naming run and channel:
    spikes (single-sample glitches, which dominate a channel's signal RMS and so its gap)
    in the ram and the fitted channels, and a flat-topped (clipped) ram or frame_m. A
    head_rel_m trace is not judged for clipping: a head resting on a stop, recorded with
    little noise, holds one value for a long time too."""
    for r in ds.runs:
        off = ram_offset(r.channel("ram_m"))
        if off:
            warn(
                f"warning: run {r.id!r}: ram_m's mean is {1e3 * off[0]:.3g} mm, beyond half"
                f" its half-range of motion ({1e3 * off[1]:.3g} mm): channels are changes"
                " from static rest, so subtract the ram's reading at rest (the model takes"
                " an offset ram as a static push on the head)"
            )
        for c in ("ram_m", *spec.channels):
            x = r.channel(c)
            k = spikes(x)
            if k.size:
                j = k[np.argmax(np.abs(x[k] - np.nanmedian(x)))]
                warn(
                    f"warning: run {r.id!r}: channel {c} has {k.size} spike(s) far outside"
                    f" the range of its other samples (the largest {x[j]:.4g} m at t ="
                    f" {r.t_s[j]:.4g} s): recorder glitches? They dominate the channel's"
                    " signal and its gap; blank them (empty cells are missing samples)"
                )
            flat = clipped(x) if c in ("ram_m", "frame_m") else None
            if flat:
                side, v, share = flat
                warn(
                    f"warning: run {r.id!r}: channel {c} sits at exactly its {side} value"
                    f" ({v:.4g} m) in {100 * share:.0f} % of its samples: clipped by the"
                    " recorder or the sensor? The fit takes the flat tops as motion"
                )


def check_calibrated_fit(cfg, spec, warn) -> None:
    """A fitted PRETEN beside `operating.calibrate_uplift`: the calibration only sets the
    start, and the fitted PRETEN no longer gives the calibrated uplift."""
    target = cfg.uplift_target_N
    if target is not None and "frame.PRETEN" in spec.parameters:
        warn(f"warning: {cfg.path}: frame.PRETEN is fitted while operating.calibrate_uplift"
             f" sets it to give {target:g} N: the calibrated value is only the fit's start,"
             " and the fitted PRETEN no longer gives that uplift (take one of the two out)")


def check_dataset(cfg, spec, ds, warn) -> None:
    """Every plausibility check of a dataset for this fit; warnings go to `warn`."""
    check_height(cfg, ds, warn)
    check_calibrated_fit(cfg, spec, warn)
    check_runs(spec, ds)
    check_frequencies(ds, warn)
    check_artefacts(spec, ds, warn)
    check_windows(spec, ds, cfg.path)


def window_notes(spec, ds) -> list[str]:
    """Log lines when windows snap to the sample grid or the time stamps jitter."""
    rate = spec.rate_hz or float(min(r.sample_rate_hz for r in ds.runs))
    n = snapped_samples(spec.window_s, rate)
    notes = []
    if abs((n - 1) / rate - spec.window_s) > 1e-9 * spec.window_s:
        notes.append(
            f"windows of {spec.window_s:g} s snap to {(n - 1) / rate:.6g} s ({n} samples at"
            f" {rate:g} Hz)"
        )
    for r in ds.runs:
        dt = np.diff(r.t_s)
        gaps = time_gaps(r.t_s)
        if gaps.size:
            k = int(gaps[np.argmax(dt[gaps])])
            notes.append(
                f"run {r.id}: {gaps.size} gap(s) in t_s (samples the recorder dropped; the"
                f" longest {dt[k]:.3g} s from t = {r.t_s[k]:.4g} s); no window spans one"
            )
            dt = np.delete(dt, gaps)
        jitter = float(np.max(np.abs(dt - np.median(dt))))
        if jitter > 1e-6 * float(np.median(dt)):
            notes.append(
                f"run {r.id}: time stamps jitter by up to {jitter:.3g} s; windows start on the"
                " nearest recorded sample and are read onto a uniform grid by interpolation"
            )
    return notes
