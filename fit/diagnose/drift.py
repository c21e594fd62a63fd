"""Slow drift and the sensors' offsets in the records (docs/diagnose.md, "Measurement
artefacts"): not physics, and not to be read as model error.

- `find_drift`: drift in the recorded traces themselves, without the model (the run's
  harmonics and slow Legendre polynomials fitted together after the start skip: what
  repeats with the drive is never drift), removed before the baseline.
- `residual_drift`: what the baseline's residual still shows, a quadratic in time per run
  and channel through the run's windows, and, where the records drift, the sensors'
  offsets (a slow physical motion is in the model, so not there); removed and the
  baseline refitted.
- `drift_series`: `residual_drift`'s corrections as series on a run's samples;
  `merge_entries`: a later round's `where` entries merged into the earlier ones.
"""

from __future__ import annotations

import math

import numpy as np

from .._ram import PASSBAND, band_sigma, lsq
from .._stats import chi2_sf
from .noise import _harmonic_cols, _legendre


def _long_run_factor(series, lags=20):
    """1 + 2 sum of the (Bartlett-weighted) autocorrelations of the pooled series: how much
    correlated residuals inflate the variance of a slope fitted through them."""
    num, den = np.zeros(lags + 1), 0.0
    for x in series:
        x = x - x.mean()
        den += float(x @ x)
        for k in range(1, min(lags, x.size - 1) + 1):
            num[k] += float(x[k:] @ x[:-k])
    if den <= 0:
        return 1.0
    rho = num[1:] / den
    w = 1.0 - np.arange(1, lags + 1) / (lags + 1)
    return float(max(1.0 + 2.0 * np.sum(w * rho), 1.0))


def residual_drift(W, model_ch, run_spans, *, sigma_m, alpha=0.01, offsets=False,
                   offsets_only=()):
    """Slow drift (and, with `offsets`, a sensor's offset): per run and channel, a quadratic
    in absolute time (and a constant) through the baseline's residual on all the run's
    windows (a drift or an offset in the data is the negative of one in the residual; what
    the model reproduces, a slow physical motion or the mean shift of a nonlinear response,
    is not in the residual; each window's mean and slope both inform it), tested together
    against their covariance (from the residual's long-run variance: correlated residuals
    count for less) at `alpha` / (runs x channels), and kept only when they move the
    channel by more than its sensor noise over the run. A slope only (and a constant), with
    a single window. Without `offsets` the run's mean is kept.

    A recorder's zero is set at the rig's static rest; drift since then leaves every later
    run with an offset as well as a slope, and the offset matters as much: the model is
    started from each window's measured positions and returns to the rig's rest, so an
    offset left in reads as a transient and a mismatch in every window. Offsets are looked
    for only in a record that drifts (the caller's choice, from `find_drift`): at a
    baseline with model error the windows' mean residual is partly that error.

    Arguments:
        W: the WindowSet; model_ch: channel -> (K, n) model traces.
        run_spans: run id -> (t_first, t_last) of the run's record, s.
        sigma_m: channel -> the sensor noise sd, m.
        offsets: fit each run-channel's constant too.
        offsets_only: (run id, channel) pairs whose drift was already taken from the record
            (`find_drift`): with `offsets`, only their constant is fitted here. The windows
            are short (a few periods), so a slope and a curve through them would also take
            part of a misfit at the drive's frequency, which a biased parameter leaves
            there, and make the biased fit look right.

    Returns:
        (entries, corrections): as `find_lines`; a correction is (coefficients of 1, s and
        s^2 - 1/3 with s = (t - mid) / half-span, the mid-time, the half-span).
    """
    entries, corr = [], {}
    n_tests = max(len(W.run_ids) * len(W.channels), 1)
    grid = np.linspace(-1.0, 1.0, 101)
    for ri, rid in enumerate(W.run_ids):
        t0, t1 = run_spans[rid]
        tm, half = 0.5 * (t0 + t1), max(0.5 * (t1 - t0), 1e-9)
        sel = np.flatnonzero(W.run == ri)
        for ci, c in enumerate(W.channels):
            deg = 0 if offsets and (rid, c) in offsets_only else (2 if sel.size >= 2 else 1)
            tt, pieces = [], []
            for k in sel:
                m = W.mask[k, ci] > 0
                if m.sum() >= 8:
                    tt.append(W.t[k][m])
                    pieces.append(model_ch[c][k][m] - W.target[k, ci][m])
            if not tt:
                continue
            s = (np.concatenate(tt) - tm) / half
            r = np.concatenate(pieces)
            X = np.stack([np.ones_like(s), s, s * s - 1.0 / 3.0][: deg + 1], axis=1)
            coef = lsq(X, r)
            res = r - X @ coef
            var = float(res @ res) / max(r.size - deg - 1, 1) * _long_run_factor(pieces)
            lo = 0 if offsets else 1  # the coefficients tested and removed
            C = np.linalg.inv(X.T @ X)[lo:, lo:] * var
            stat = float(coef[lo:] @ np.linalg.solve(C, coef[lo:]))
            p = chi2_sf(stat, deg + 1 - lo)
            b = -coef  # in the data
            if not offsets:
                b[0] = 0.0
            slow = np.stack([grid, grid * grid - 1.0 / 3.0][:deg], axis=1) @ b[1:] if deg else 0.0
            size = float(np.ptp(slow))  # the drift over the run
            if p > alpha / n_tests or max(size, abs(b[0])) <= sigma_m.get(c, 0.0):
                continue
            corr[rid, c] = (b, tm, half)
            entries.append({
                "kind": "artefact",
                "what": "drift",
                "frequency_hz": None,
                "channel": c,
                "run": rid,
                "amplitude_m": size,
                "offset_m": float(b[0]),
                "rate_m_s": float(b[1] / half) if deg else 0.0,
                "p_value": p,
                "seen_in": "residual",
            })
    return entries, corr


def drift_series(ds, corr):
    """The drift corrections of `residual_drift` as series on each run's samples."""
    out = {}
    for (rid, c), (b, tm, half) in corr.items():
        s = (ds.run(rid).t_s - tm) / half
        out[rid, c] = np.stack([np.ones_like(s), s, s * s - 1.0 / 3.0][: b.size], axis=1) @ b
    return out


DRIFT_BAND_HZ = 0.25  # drift: what varies no faster than this (and a quarter of the drive)
DRIFT_MAX_DEGREE = 10
_DRIFT_HARMONICS = 16  # harmonics of f / 2 (to 8 f) fitted with the drift


def drift_degree(span_s, f):
    """Legendre degree of the drift basis over `span_s` seconds of a run driven at f Hz: a
    trend (degree 1) plus a wander up to f_c = min(DRIFT_BAND_HZ, f / 4) (a degree-d
    polynomial swings through about d / 2 cycles: 2 span f_c more), at most
    DRIFT_MAX_DEGREE; 0 (no estimate) when 2 span f_c is under 1: over so short a record a
    slow drift cannot be told from the rig's own settling, which the fit's windows model."""
    n = 2.0 * span_s * min(DRIFT_BAND_HZ, f / 4.0)
    return 0 if n < 1.0 else int(min(math.ceil(n) + 1, DRIFT_MAX_DEGREE))


def record_drift(t, x, f, rate, *, span, skip_s):
    """Slow drift in one recorded channel, without the model: after the start (`skip_s`),
    least squares of the run's harmonics of f / 2 (to 8 f, below 0.45 x rate: a steady
    sine-driven rig repeats at f, or at f / 2 when it halves) together with Legendre
    polynomials over the run's span (degree `drift_degree`), so that what the rig does at
    the drive's harmonics cannot enter the drift, and what repeats is never called drift.

    Arguments:
        t, x: the channel's finite samples (s, m); f: the drive, Hz; rate: samples/s.
        span: (t_first, t_last) of the run's record (the polynomials' domain).

    Returns:
        (b, stat, dof, size, sigma): the drift's Legendre coefficients (degree 1..d; their
        mean over the run is 0), its chi2_d statistic against the coefficients' covariance
        (the residual's long-run variance: correlated noise counts for less), d, the drift's
        peak-to-peak after the start, and the residual's passband noise sd; None when the
        record after the start is too short (under 2 drive periods or 64 samples, or too
        short for a drift: `drift_degree` 0).
    """
    t0, t1 = span
    keep = t >= t0 + skip_s
    t, x = t[keep], x[keep]
    if t.size < 64 or (t[-1] - t[0]) * f < 2.0:
        return None
    deg = drift_degree(t[-1] - t[0], f)
    if deg == 0:
        return None
    cols = _harmonic_cols(t, f, rate, top=_DRIFT_HARMONICS)
    X = np.column_stack([np.ones_like(t), *cols, *_legendre(t, deg, span)])
    coef = lsq(X, x)
    res = x - X @ coef
    b = coef[-deg:]
    dof = max(t.size - X.shape[1], 1)
    var = float(res @ res) / dof * _long_run_factor([res])
    try:
        C = np.linalg.inv(X.T @ X)[-deg:, -deg:] * var
        stat = float(b @ np.linalg.solve(C, b))
    except np.linalg.LinAlgError:
        return None
    grid = np.linspace(t[0], t[-1], 201)
    size = float(np.ptp(np.stack(_legendre(grid, deg, span), axis=1) @ b))
    sigma = band_sigma(res, *PASSBAND)  # below any anti-alias filter
    return b, stat, deg, size, sigma


def find_drift(ds, freqs, *, channels, skip_s, alpha=0.01):
    """Slow drift in the recorded channels (`record_drift` per run and channel), kept when its
    coefficients are significant at `alpha` / (runs x channels) and it moves the channel by
    more than its noise sd over the run.

    Returns:
        (entries, corrections, examined): as `find_lines`; a correction is the drift's
        series on the run's samples (its polynomial, of zero mean over the run's span, after
        the start skip; held at its first value over the start); examined: the (run id,
        channel) pairs whose record was long enough to be looked at.
    """
    entries, corr, examined = [], {}, set()
    n_tests = max(len(ds.runs) * len(channels), 1)
    for r in ds.runs:
        span = (float(r.t_s[0]), float(r.t_s[-1]))
        for c in channels:
            if c not in r.channels:
                continue
            x = r.channel(c)
            ok = np.isfinite(x)
            got = record_drift(r.t_s[ok], x[ok], freqs[r.id], r.sample_rate_hz, span=span,
                               skip_s=skip_s)
            if got is None:
                continue
            examined.add((r.id, c))
            b, stat, deg, size, sigma = got
            p = chi2_sf(stat, deg)
            if p > alpha / n_tests or not size > sigma:
                continue
            # over the start (not fitted) the drift is held at its first fitted value
            held = np.maximum(r.t_s, r.t_s[ok][r.t_s[ok] >= span[0] + skip_s][0])
            P = np.stack(_legendre(held, deg, span), axis=1)
            corr[r.id, c] = P @ b
            entries.append({
                "kind": "artefact",
                "what": "drift",
                "frequency_hz": None,
                "channel": c,
                "run": r.id,
                "amplitude_m": size,
                "rate_m_s": float((P[-1] @ b - P[0] @ b) / (span[1] - span[0])),
                "p_value": p,
                "seen_in": "record",
            })
    return entries, corr, examined


def drifting_sensors(entries, examined) -> tuple[list, list]:
    """(drifting, alone): the `find_drift` entries that say a sensor drifts, and the rest.

    A sensor that drifts does so in every run it records, so a channel counts as drifting
    where its records drift in at least two runs (or in the one run examined). A slow motion
    in one run of a channel alone is that run's settling or a chance detection: on rigsim's
    1 kg head mode (fresh draw; no drift made) one run's frame channel "drifted" by 25 um
    (p = 3e-4), and the offsets then read from the baseline's residual took the missing
    mode's mean shift in four other runs (up to 165 um) for sensor offsets. On rigsim's
    drifting recorders 15-20 of 21 run-channels drift."""
    runs = {}
    for rid, c in examined:
        runs.setdefault(c, set()).add(rid)
    hits = {}
    for e in entries:
        hits.setdefault(e["channel"], set()).add(e["run"])
    drifting = {c for c, rs in hits.items() if len(rs) >= min(2, len(runs.get(c, rs)))}
    return ([e for e in entries if e["channel"] in drifting],
            [e for e in entries if e["channel"] not in drifting])


def merge_entries(artefacts, found):
    """The artefact list with the residual's offsets and drift of a later round added: a
    run-channel seen again has its entry's offset, slope and size summed, not repeated."""
    out = list(artefacts)
    at = {(e["run"], e["channel"]): i for i, e in enumerate(out)
          if e["what"] == "drift" and e.get("seen_in") == "residual"}
    for e in found:
        i = at.get((e["run"], e["channel"]))
        if i is None:
            out.append(e)
            continue
        old = dict(out[i])
        for k in ("offset_m", "rate_m_s", "amplitude_m"):
            old[k] = old[k] + e[k]
        old["p_value"] = min(old["p_value"], e["p_value"])
        out[i] = old
    return out
