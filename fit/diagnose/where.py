"""Where the fitted model misses the data: by run, channel, harmonic and phase of the cycle,
against the noise model."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._stats import chi2_sf
from .noise_model import NoiseModel
from .stats import ljung_box

_HARMONICS = (("f/2", 0.5), ("f", 1.0), ("3f/2", 1.5), ("2f", 2.0), ("3f", 3.0), ("4f", 4.0))


def _harmonic_shares(t, x, f, rate):
    """Least-squares amplitudes of x at the harmonics of f (and a constant): share of x's
    power (mean removed) in each, and in what is left."""
    t = t - t[0]
    cols, names = [np.ones_like(t)], []
    for name, k in _HARMONICS:
        if k * f < 0.45 * rate:
            cols += [np.cos(2 * np.pi * k * f * t), np.sin(2 * np.pi * k * f * t)]
            names.append(name)
    X = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(X, x, rcond=None)
    # regressors over a short window are not orthogonal: shares are normalised to sum to 1
    out, fitted = {}, X[:, :1] @ coef[:1]
    for i, name in enumerate(names):
        part = X[:, 1 + 2 * i : 3 + 2 * i] @ coef[1 + 2 * i : 3 + 2 * i]
        out[name] = float(np.sum(part**2))
        fitted = fitted + part
    out["rest"] = float(np.sum((x - fitted) ** 2))
    total = sum(out.values()) + 1e-300
    return {k: v / total for k, v in out.items()}


def _groups(d: dict) -> dict:
    return {
        "subharmonic": d.get("f/2", 0.0) + d.get("3f/2", 0.0),
        "fundamental": d.get("f", 0.0),
        "higher_harmonics": d.get("2f", 0.0) + d.get("3f", 0.0) + d.get("4f", 0.0),
        "broadband": d.get("rest", 0.0),
    }


@dataclasses.dataclass
class _Sums:
    """What one run-channel's windows add up to."""

    res: list = dataclasses.field(default_factory=list)
    sig: list = dataclasses.field(default_factory=list)
    q: float = 0.0  # Ljung-Box statistic
    dof: int = 0
    xc: float = 0.0  # largest sqrt(n) |rho| against the ram
    n_lags: int = 1
    h_pow: dict = dataclasses.field(default_factory=dict)
    cls: dict = dataclasses.field(
        default_factory=lambda: {"on_stops": 0.0, "broken_away": 0.0, "contact_mismatch": 0.0}
    )
    cls_n: dict = dataclasses.field(
        default_factory=lambda: {"on_stops": 0, "broken_away": 0, "contact_mismatch": 0}
    )


def _ram_xcorr(acc: _Sums, pr, ram, f, rate) -> None:
    """The whitened residual `pr` against the ram, lags 0 .. one period."""
    L = int(min(max(rate / max(f, 1e-3), 2), 50, ram.size // 4))
    acc.n_lags = max(acc.n_lags, L + 1)
    nr = float(np.dot(ram, ram))
    if nr > 0:
        for lag in range(L + 1):
            rho = float(np.dot(pr[lag:], ram[: ram.size - lag])) / math.sqrt(
                nr * max(float(np.dot(pr[lag:], pr[lag:])), 1e-300)
            )
            acc.xc = max(acc.xc, abs(rho) * math.sqrt(pr.size - lag))


def _phase(acc: _Sums, hd, hm, res, thr) -> None:
    """The residual's power with the head on its stops, broken away (data and model), or
    the two disagreeing about contact; `thr` below rest counts as broken away."""
    away_d, away_m = hd < -thr, hm < -thr
    for name, s_ in (
        ("on_stops", ~away_d & ~away_m),
        ("broken_away", away_d & away_m),
        ("contact_mismatch", away_d != away_m),
    ):
        acc.cls[name] += float(np.sum(res[s_] ** 2))
        acc.cls_n[name] += int(s_.sum())


def _sums(W, W_noise, model_ch, rt, noise, scale, *, ri, ci, f, lags, rate) -> _Sums:
    acc = _Sums()
    n = W.t.shape[1]
    c = W.channels[ci]
    hc = W.channels.index("head_rel_m") if "head_rel_m" in W.channels else None
    for k in np.flatnonzero(W.run == ri):
        m = W.mask[k, ci] > 0
        if m.sum() < 8:
            continue
        data = W.target[k, ci][m]
        res = model_ch[c][k][m] - data
        acc.res.append(res)
        acc.sig.append(data)
        mn = W_noise.mask[k, ci] > 0
        pr = rt[k, ci * n : ci * n + int(mn.sum())]
        acc.q += ljung_box(pr, lags)
        acc.dof += lags
        e2 = float(np.sum((res - res.mean()) ** 2))
        for name, v in _harmonic_shares(W.t[k][m], res, f, rate).items():
            acc.h_pow[name] = acc.h_pow.get(name, 0.0) + v * e2
        _ram_xcorr(acc, pr, W.ram[k][mn] - W.ram[k][mn].mean(), f, rate)
        if hc is not None:
            hd = W.target[k, hc][m]
            # 4 noise sigma, or a twentieth of the head's motion in this window
            # (no fixed length: any amplitude)
            thr = max(4.0 * noise.sigma_out[ri, hc] / scale[hc],
                      0.05 * float(np.sqrt(np.mean((hd - hd.mean()) ** 2))))
            _phase(acc, hd, model_ch["head_rel_m"][k][m], res, thr)
    return acc


def _phase_doc(acc: _Sums) -> dict:
    tot_cls = sum(acc.cls.values()) + 1e-300
    return {
        name: {
            "share": acc.cls[name] / tot_cls,
            "samples": acc.cls_n[name],
            "rms_residual_m": (
                math.sqrt(acc.cls[name] / acc.cls_n[name]) if acc.cls_n[name] else None
            ),
        }
        for name in acc.cls
    }


def _entry(acc: _Sums, *, noise, scale, ri, ci, n_windows, has_head) -> dict:
    """One run-channel's gap, noise floor, harmonics, phase and noise tests."""
    res = np.concatenate(acc.res)
    sig = np.concatenate(acc.sig)
    rms_res = float(np.sqrt(np.mean(res**2)))
    rms_sig = float(np.sqrt(np.mean((sig - sig.mean()) ** 2)))
    sigma_n = float(np.sqrt(noise.variance()[ri, ci])) / scale[ci]
    gap = rms_res / max(rms_sig, 1e-12)
    floor = sigma_n / max(rms_sig, 1e-12)
    p_lb = chi2_sf(acc.q, acc.dof) if acc.dof else 1.0
    # sqrt(n) |rho| ~ |N(0, 1)| for white residuals; Bonferroni over the lags
    p_xc = min(1.0, math.erfc(acc.xc / math.sqrt(2.0)) * acc.n_lags * n_windows)
    tot_h = sum(acc.h_pow.values()) + 1e-300
    h = {k2: v / tot_h for k2, v in acc.h_pow.items()}
    return {
        "gap": gap,
        "noise_floor": floor,
        "excess_gap": math.sqrt(max(gap**2 - floor**2, 0.0)),
        "rms_residual_m": rms_res,
        "rms_signal_m": rms_sig,
        "noise_m": {
            "sensor": float(noise.sigma_out[ri, ci] / scale[ci]),
            "ram_propagated": float(np.sqrt(noise.gamma_ram[ri, ci, 0]) / scale[ci]),
            "ram_sensor": float(noise.sigma_ram_m[ri]),
        },
        "harmonics": {k2: round(v, 4) for k2, v in h.items()},
        "components": {k2: round(v, 4) for k2, v in _groups(h).items()},
        "phase": _phase_doc(acc) if has_head else None,
        "ljung_box": {"Q": acc.q, "dof": acc.dof, "p": p_lb},
        "ram_xcorr": {"max_z": acc.xc, "p": p_xc},
    }


def where_analysis(W, W_noise, rt, *, model_ch, noise: NoiseModel, scale, ds, spec, freqs,
                   opts, rate, roles):
    """Per run and channel: gap, noise floor, harmonics, phase of the cycle, noise tests.

    `rt` is the whitened, projected residual on `W_noise` (W with the start of each window
    masked; each channel block holds its scored samples first, in time order): white with
    unit variance if the residual is noise alone.
    """
    out = []
    for ri, rid in enumerate(W.run_ids):
        run = ds.run(rid)
        f = freqs[rid]
        for ci, c in enumerate(W.channels):
            acc = _sums(W, W_noise, model_ch, rt, noise, scale, ri=ri, ci=ci, f=f,
                        lags=opts.ljung_box_lags, rate=rate)
            if not acc.res:
                continue
            head = {
                "run": rid,
                "frequency_hz": run.frequency_hz,
                "excitation_hz": f,
                "band": spec.band(run.frequency_hz),
                "role": roles.get(rid, "fit"),
                "channel": c,
            }
            out.append(head | _entry(acc, noise=noise, scale=scale, ri=ri, ci=ci,
                                     n_windows=int(np.sum(W.run == ri)),
                                     has_head="head_rel_m" in W.channels))
    n_tests = max(len(out), 1)
    alpha = opts.alpha_noise
    for e in out:
        e["white"] = bool(e["ljung_box"]["p"] > alpha / n_tests)
        e["uncorrelated_with_ram"] = bool(e["ram_xcorr"]["p"] > alpha / n_tests)
        e["model_error"] = bool(not (e["white"] and e["uncorrelated_with_ram"]))
    return out
