"""Constants, helpers and the longer rows of `benchmarks.sweep` (gradient, batching, scaling,
solvers), kept apart so that each file stays readable; `Bench` mixes them in."""

import resource
import time

import numpy as np

FREQS = tuple(float(f) for f in [*range(1, 15), 16, 18, 20])
AMP = 0.005
RATE = 500.0
HEIGHT = 2.0
GRAD_KEYS = ("head.K_h", "head.B_h", "head.BRKWY", "rig.K_f", "rig.m_red")
TARGETS = {
    "vs_solve_ivp": 100.0,
    "vs_numba_prange": 1.0,
    "grad_over_forward": 4.0,
    "cold2_s": 10.0,
    "fit_s": 20.0,
    "diagnose_s": 60.0,
    "study_1000_s": 60.0,
}


def _best(fn, repeat):
    """(min wall time over `repeat` calls, last result)."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def _maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class ExtraRows:
    """Rows that need a `Bench` (self.pj, self.sweep, self.row, self.ref_frame ...)."""

    def gradient(self) -> None:
        import equinox as eqx
        import jax
        import jax.numpy as jnp

        pj = self.pj
        dur = 2.0 if self.quick else self.duration
        ts = jnp.asarray(self.ts[: int(round(dur * RATE)) + 1])
        n = ts.shape[0]
        freqs = jnp.asarray(FREQS)
        getters = [pj.leaf_getter(k) for k in GRAD_KEYS]
        logp0 = jnp.log(jnp.array([float(g(self.model)) for g in getters]))
        ref_f = jnp.asarray(self.ref_frame[:, :n])
        ref_h = jnp.asarray(self.ref_head[:, :n])
        model = self.model

        def traces(logp, options):
            m = model
            for get, v in zip(getters, logp):
                m = eqx.tree_at(get, m, jnp.exp(v))
            fields = eqx.filter_vmap(
                lambda f: pj.make_field(m, pj.RamLoad(pj.Sine(AMP, f)), HEIGHT)
            )(freqs)
            sim = pj.simulate_batch(fields, ts=ts, options=options, throw=False)
            return sim.channels["frame_m"] - ref_f, sim.channels["head_rel_m"] - ref_h

        def loss(logp):
            rf, rh = traces(logp, pj.SolverOptions())
            return jnp.sum(rf**2) + jnp.sum(rh**2)

        def loss_ckpt(logp):
            rf, rh = traces(logp, pj.SolverOptions(checkpoints=checkpoints))
            return jnp.sum(rf**2) + jnp.sum(rh**2)

        checkpoints = int(1.3 * self.steps.max() * dur / self.duration) + 1000
        fwd_opts = pj.SolverOptions(adjoint="forward")
        f = jax.jit(loss)
        g = jax.jit(jax.grad(loss))
        gc = jax.jit(jax.grad(loss_ckpt))
        J = jax.jit(jax.jacfwd(lambda p: jnp.concatenate([r.ravel() for r in traces(p, fwd_opts)])))
        p = logp0 + jnp.array([0.05, -0.05, 0.02, -0.05, 0.05])
        out = {}
        for name, fn in (("forward", f), ("grad", g), ("grad_ckpt", gc), ("jacfwd", J)):
            t = time.perf_counter()
            jax.block_until_ready(fn(p))
            first = time.perf_counter() - t
            sec, _ = _best(lambda fn=fn: jax.block_until_ready(fn(p)), 1)
            out[name] = (sec, first)
        self.grad_ratio = out["grad"][0] / out["forward"][0]
        self.grad_ckpt_ratio = out["grad_ckpt"][0] / out["forward"][0]
        self.jacfwd_ratio = out["jacfwd"][0] / out["forward"][0]
        self.notes["gradient"] = {k: {"warm_s": v[0], "first_s": v[1]} for k, v in out.items()}
        where = f"17 runs x {dur:g} s, 5 parameters"
        self.row("trace loss, forward (jit)", out["forward"][0], note=where)
        self.row(
            "jax.grad of the loss (RecursiveCheckpointAdjoint)",
            out["grad"][0],
            note=f"{self.grad_ratio:.2f}x forward; compile {out['grad'][1]:.0f} s",
        )
        self.row(
            f"jax.grad, checkpoints={checkpoints}",
            out["grad_ckpt"][0],
            note=f"{out['grad_ckpt'][0] / out['forward'][0]:.2f}x forward; a checkpoint per step",
        )
        self.row(
            "jax.jacfwd of the residuals (ForwardMode)",
            out["jacfwd"][0],
            note=f"{out['jacfwd'][0] / out['forward'][0]:.2f}x forward;"
            f" {n * 2 * len(FREQS)} x 5 Jacobian for Levenberg-Marquardt",
        )
        self.notes["maxrss_after_gradient_mb"] = _maxrss_mb()

    def batching(self) -> None:

        pj = self.pj
        model = self.model
        vmap = pj.SolverOptions(batch="vmap")

        def loop():
            return [
                pj.simulate(model, pj.RamLoad(pj.Sine(AMP, f)), height=HEIGHT, ts=self.ts)
                for f in FREQS
            ]

        for name, fn in (
            ("vmap (lockstep)", lambda: self.sweep(options=vmap)),
            ("Python loop of jitted single runs", loop),
        ):
            t = time.perf_counter()
            out = fn()
            first = time.perf_counter() - t
            sec, out = _best(fn, 2)
            frame = (
                np.stack([np.asarray(s.channels["frame_m"]) for s in out])
                if isinstance(out, list)
                else np.asarray(out.channels["frame_m"])
            )
            self.row(f"pantojax warm, {name}", sec, self.err_mm(frame), f"first {first:.1f} s")
            self.notes[f"batch_{name}"] = sec

    def scaling(self) -> None:
        for width in (1, 4, 17, 64):
            freqs = (
                FREQS
                if width == 17
                else tuple(np.linspace(1.0, 20.0, width))
                if width > 1
                else (6.0,)
            )
            self.sweep(freqs=freqs)
            sec, sim = _best(lambda freqs=freqs: self.sweep(freqs=freqs), 2)
            self.row(
                f"width {width:>2} runs x {self.duration:g} s",
                sec,
                note=f"{sec / width * 1e3:.0f} ms per run; max steps {int(np.max(sim.num_steps))}",
            )
        for dur in (5.0, 10.0, 20.0):
            if dur > self.duration:
                continue
            self.sweep(duration=dur)
            sec, _ = _best(lambda dur=dur: self.sweep(duration=dur), 2)
            self.row(f"17 runs x {dur:g} s", sec, note=f"{sec / dur * 1e3:.0f} ms per simulated s")

    def solvers(self) -> None:
        pj = self.pj
        explicit = ("tsit5", "dopri5", "dopri8")
        grid = (
            [(s, 1e-6) for s in explicit]
            if self.quick
            else [(s, r) for s in explicit for r in (1e-5, 1e-6, 1e-7)]
        )
        # The implicit solver is 10-100x slower (the classic runtime runs its linear solves
        # slowly): one tolerance, one 6 Hz run of 0.5 s, the time scaled to the full sweep.
        if not self.quick:
            grid.append(("kvaerno5", 1e-6))
        self.notes["solvers"] = []
        for solver, rtol in grid:
            opts = pj.SolverOptions(solver=solver, rtol=rtol, atol=rtol * 1e-3)
            rows, dur = slice(None), self.duration
            if solver == "kvaerno5":
                rows, dur = [5], 0.5
            freqs = tuple(float(f) for f in np.asarray(FREQS)[rows])
            kw = dict(duration=dur, freqs=freqs, options=opts, throw=False)
            t = time.perf_counter()
            sim = self.sweep(**kw)
            first = time.perf_counter() - t
            sec, sim = _best(lambda kw=kw: self.sweep(**kw), 1)
            ok = bool(np.all(sim.ok()))
            err = self.err_mm(sim.channels["frame_m"], rows) if ok else float("nan")
            scale = self.duration / dur * len(FREQS) / len(freqs)
            timed = f"; timed {len(freqs)} runs x {dur:g} s ({sec:.2f} s), scaled x {scale:.0f}"
            self.row(
                f"{solver} rtol {rtol:g} atol {rtol * 1e-3:g}",
                sec * scale,
                err,
                f"max steps {int(np.max(sim.num_steps))}; first {first:.1f} s"
                + (timed if scale != 1 else "")
                + ("" if ok else "; FAILED"),
            )
            self.notes["solvers"].append(
                {"solver": solver, "rtol": rtol, "seconds": sec * scale, "err_mm": err, "ok": ok}
            )
