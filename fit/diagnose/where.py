"""Where the fitted model misses the data: by run, channel, harmonic and phase of the cycle,
against the noise model."""

from __future__ import annotations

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


def where_analysis(W, W_noise, model_ch, rt, noise: NoiseModel, scale, ds, spec, freqs, opts,
                   rate, roles):
    """Per run and channel: gap, noise floor, harmonics, phase of the cycle, noise tests.

    `rt` is the whitened, projected residual on `W_noise` (W with the start of each window
    masked; each channel block holds its scored samples first, in time order): white with
    unit variance if the residual is noise alone.
    """
    out = []
    lags = opts["ljung_box_lags"]
    n = W.t.shape[1]
    hc = W.channels.index("head_rel_m") if "head_rel_m" in W.channels else None
    for ri, rid in enumerate(W.run_ids):
        sel = np.flatnonzero(W.run == ri)
        run = ds.run(rid)
        f = freqs[rid]
        for ci, c in enumerate(W.channels):
            res_all, sig_all = [], []
            q_total, dof_total, xc, n_lags = 0.0, 0, 0.0, 1
            h_pow: dict = {}
            cls = {"on_stops": 0.0, "broken_away": 0.0, "contact_mismatch": 0.0}
            cls_n = dict.fromkeys(cls, 0)
            for k in sel:
                m = W.mask[k, ci] > 0
                if m.sum() < 8:
                    continue
                data = W.target[k, ci][m]
                res = model_ch[c][k][m] - data
                res_all.append(res)
                sig_all.append(data)
                mn = W_noise.mask[k, ci] > 0
                pr = rt[k, ci * n : ci * n + int(mn.sum())]
                q_total += ljung_box(pr, lags)
                dof_total += lags
                e2 = float(np.sum((res - res.mean()) ** 2))
                for name, v in _harmonic_shares(W.t[k][m], res, f, rate).items():
                    h_pow[name] = h_pow.get(name, 0.0) + v * e2
                # whitened residual against the ram, lags 0 .. one period
                ram = W.ram[k][mn] - W.ram[k][mn].mean()
                L = int(min(max(rate / max(f, 1e-3), 2), 50, ram.size // 4))
                n_lags = max(n_lags, L + 1)
                nr = float(np.dot(ram, ram))
                if nr > 0:
                    for lag in range(L + 1):
                        rho = float(np.dot(pr[lag:], ram[: ram.size - lag])) / math.sqrt(
                            nr * max(float(np.dot(pr[lag:], pr[lag:])), 1e-300)
                        )
                        xc = max(xc, abs(rho) * math.sqrt(pr.size - lag))
                if hc is not None:
                    hd = W.target[k, hc][m]
                    hm = model_ch["head_rel_m"][k][m]
                    # 4 noise sigma, or a twentieth of the head's motion in this window
                    # (no fixed length: any amplitude)
                    thr = max(4.0 * noise.sigma_out[ri, hc] / scale[hc],
                              0.05 * float(np.sqrt(np.mean((hd - hd.mean()) ** 2))))
                    away_d, away_m = hd < -thr, hm < -thr
                    for name, s_ in (
                        ("on_stops", ~away_d & ~away_m),
                        ("broken_away", away_d & away_m),
                        ("contact_mismatch", away_d != away_m),
                    ):
                        cls[name] += float(np.sum(res[s_] ** 2))
                        cls_n[name] += int(s_.sum())
            if not res_all:
                continue
            res = np.concatenate(res_all)
            sig = np.concatenate(sig_all)
            rms_res = float(np.sqrt(np.mean(res**2)))
            rms_sig = float(np.sqrt(np.mean((sig - sig.mean()) ** 2)))
            sigma_n = float(np.sqrt(noise.variance()[ri, ci])) / scale[ci]
            gap = rms_res / max(rms_sig, 1e-12)
            floor = sigma_n / max(rms_sig, 1e-12)
            excess = math.sqrt(max(gap**2 - floor**2, 0.0))
            p_lb = chi2_sf(q_total, dof_total) if dof_total else 1.0
            # sqrt(n) |rho| ~ |N(0, 1)| for white residuals; Bonferroni over the lags
            p_xc = min(1.0, math.erfc(xc / math.sqrt(2.0)) * n_lags * len(sel))
            tot_h = sum(h_pow.values()) + 1e-300
            h = {k2: v / tot_h for k2, v in h_pow.items()}
            tot_cls = sum(cls.values()) + 1e-300
            out.append(
                {
                    "run": rid,
                    "frequency_hz": run.frequency_hz,
                    "excitation_hz": f,
                    "band": spec.band(run.frequency_hz),
                    "role": roles.get(rid, "fit"),
                    "channel": c,
                    "gap": gap,
                    "noise_floor": floor,
                    "excess_gap": excess,
                    "rms_residual_m": rms_res,
                    "rms_signal_m": rms_sig,
                    "noise_m": {
                        "sensor": float(noise.sigma_out[ri, ci] / scale[ci]),
                        "ram_propagated": float(np.sqrt(noise.gamma_ram[ri, ci, 0]) / scale[ci]),
                        "ram_sensor": float(noise.sigma_ram_m[ri]),
                    },
                    "harmonics": {k2: round(v, 4) for k2, v in h.items()},
                    "components": {k2: round(v, 4) for k2, v in _groups(h).items()},
                    "phase": (
                        {
                            name: {
                                "share": cls[name] / tot_cls,
                                "samples": cls_n[name],
                                "rms_residual_m": (
                                    math.sqrt(cls[name] / cls_n[name]) if cls_n[name] else None
                                ),
                            }
                            for name in cls
                        }
                        if hc is not None
                        else None
                    ),
                    "ljung_box": {"Q": q_total, "dof": dof_total, "p": p_lb},
                    "ram_xcorr": {"max_z": xc, "p": p_xc},
                }
            )
    n_tests = max(len(out), 1)
    alpha = opts["alpha_noise"]
    for e in out:
        e["white"] = bool(e["ljung_box"]["p"] > alpha / n_tests)
        e["uncorrelated_with_ram"] = bool(e["ram_xcorr"]["p"] > alpha / n_tests)
        e["model_error"] = bool(not (e["white"] and e["uncorrelated_with_ram"]))
    return out
