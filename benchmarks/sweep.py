"""`python -m benchmarks.sweep [--quick] [--json FILE]`: the simulator against the baselines.

The thesis's frequency sweep: 17 rig runs (1-14, 16, 18, 20 Hz, 5 mm ram, 20 s each, saved at
500 Hz). Every time is printed beside its accuracy, the largest frame_m error (mm) against a
tight reference (diffrax Dopri8, rtol 1e-10, atol 1e-12), so that speed is compared at
matched accuracy. Rows:

* this simulator warm (compiled) and cold (a fresh process; with and without JAX's
  persistent compilation cache, and a second cold start that finds the cache filled);
* scipy.integrate.solve_ivp RK45 and LSODA on a numpy port of the same vector field
  (benchmarks/_numpy_model.py); a few runs are timed and scaled to 17 by step counts;
* a numba-compiled Dormand-Prince 5(4) loop with the same tolerances (skipped without numba);
* the gradient of a trace loss over the sweep (reverse and forward mode) over the forward time;
* peak memory; vmap against a Python loop and lax.map; scaling with sweep width and duration;
  solver and tolerance choices (the reasoning for the defaults is in benchmarks/README.md).

Default run: about 5 minutes on 2 cores; --quick (5 s runs, fewer rows): about 1 minute.
"""

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

FREQS = tuple(float(f) for f in [*range(1, 15), 16, 18, 20])
AMP = 0.005
RATE = 500.0
HEIGHT = 2.0
GRAD_KEYS = ("head.K_h", "head.B_h", "head.BRKWY", "rig.K_f", "rig.m_red")
TARGETS = {"vs_solve_ivp": 100.0, "vs_numba": 1.0, "grad_over_forward": 3.0, "cold2_s": 10.0}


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


# --------------------------------------------------------------------------------------------
# A child process: cold start, persistent cache, frame-term variants


def _child(spec: dict) -> None:
    t_start = time.perf_counter()
    import jax

    if spec.get("cache_dir"):
        jax.config.update("jax_compilation_cache_dir", spec["cache_dir"])
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    import pantojax as pj

    if spec.get("frame") == "autodiff":
        from pantojax import _frame, _rig

        def autodiff_terms(fr, th):
            return _frame.generalized_inertia(fr, th), _frame.centripetal(fr, th)

        _rig.inertia_terms = autodiff_terms
    model = pj.load_config("bs129.yaml").model
    t_import = time.perf_counter() - t_start

    def run():
        return pj.sweep(model, frequencies=FREQS, height=HEIGHT, duration=spec["duration"])

    t = time.perf_counter()
    sim = run()
    first = time.perf_counter() - t
    warm = _best(run, spec.get("repeat", 0))[0] if spec.get("repeat") else None
    print(
        "CHILD "
        + json.dumps(
            {
                "import_s": t_import,
                "first_s": first,
                "warm_s": warm,
                "total_s": time.perf_counter() - t_start,
                "maxrss_mb": _maxrss_mb(),
                "steps_max": int(np.max(sim.num_steps)),
            }
        )
    )


def _spawn(spec: dict, env: dict | None = None) -> dict:
    t = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.sweep", "--child", json.dumps(spec)],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, **(env or {})},
    )
    wall = time.perf_counter() - t
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("CHILD ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"child failed ({proc.returncode}): {proc.stderr[-2000:]}")
    doc = json.loads(lines[-1][6:])
    doc["process_wall_s"] = wall
    return doc


# --------------------------------------------------------------------------------------------
# The benchmark


class Bench:
    def __init__(self, quick: bool):
        import jax

        import pantojax as pj

        self.jax, self.pj = jax, pj
        self.quick = quick
        self.duration = 5.0 if quick else 20.0
        self.model = pj.load_config("bs129.yaml").model
        self.rows: list[dict] = []
        self.notes: dict = {}
        self.ts = np.arange(int(round(self.duration * RATE)) + 1) / RATE

    def say(self, msg: str) -> None:
        print(msg, flush=True)

    def row(self, name, seconds, err_mm=None, note="", **extra) -> None:
        r = {"name": name, "seconds": seconds, "frame_err_mm": err_mm, "note": note, **extra}
        self.rows.append(r)
        err = "" if err_mm is None else f"{err_mm:11.2e}"
        self.say(f"  {name:<44} {seconds:9.3f} s {err:>11}  {note}")

    def err_mm(self, frame_m, rows=slice(None)) -> float:
        frame_m = np.asarray(frame_m)
        ref = self.ref_frame[rows, : frame_m.shape[-1]]
        return float(np.max(np.abs(frame_m - ref))) * 1e3

    def sweep(self, duration=None, freqs=FREQS, options=None, **kw):
        opts = options or self.pj.SolverOptions()
        return self.pj.sweep(
            self.model,
            frequencies=freqs,
            height=HEIGHT,
            duration=duration or self.duration,
            options=opts,
            **kw,
        )

    # -- rows ----------------------------------------------------------------------------------

    def environment(self) -> None:
        jax = self.jax
        load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
        self.notes["environment"] = {
            "python": platform.python_version(),
            "jax": jax.__version__,
            "classic_cpu_runtime": self.pj.classic_cpu_runtime(),
            "cpus": os.cpu_count(),
            "load_average": load,
            "device": str(jax.devices()[0]),
        }
        self.say(
            f"jax {jax.__version__} ({'classic' if self.pj.classic_cpu_runtime() else 'thunk'}"
            f" CPU runtime), python {platform.python_version()}, {os.cpu_count()} CPUs,"
            f" load average {load[0]:.1f} (timings on a shared machine move by 2x)"
        )
        self.say(
            f"sweep: {len(FREQS)} runs, {self.duration:g} s each, {AMP * 1e3:g} mm, saved at"
            f" {RATE:g} Hz; error = max |frame_m - reference| over all runs, mm"
        )

    def reference(self) -> None:
        opts = self.pj.SolverOptions(solver="dopri8", rtol=1e-10, atol=1e-12, max_steps=2_000_000)
        t = time.perf_counter()
        ref = self.sweep(options=opts)
        self.ref_frame = np.asarray(ref.channels["frame_m"])
        self.ref_head = np.asarray(ref.channels["head_rel_m"])
        self.row(
            "reference: diffrax Dopri8 rtol 1e-10",
            time.perf_counter() - t,
            note=f"compile included; max steps {int(np.max(ref.num_steps))}",
        )

    def warm(self) -> None:
        t = time.perf_counter()
        self.sweep()
        first = time.perf_counter() - t
        sec, sim = _best(self.sweep, 2 if self.quick else 3)
        steps = np.asarray(sim.num_steps)
        self.warm_s = sec
        self.steps = steps
        self.notes["steps"] = {"per_run": steps.tolist(), "max": int(steps.max())}
        self.row(
            "pantojax warm (default: lax.map, Tsit5 1e-6)",
            sec,
            self.err_mm(sim.channels["frame_m"]),
            f"steps {steps.min()}..{steps.max()}, sum {steps.sum()};"
            f" {sec / steps.sum() * 1e6:.2f} us per run-step",
        )
        self.row("pantojax first call in this process", first, note="trace + compile + run")
        self.notes["maxrss_after_forward_mb"] = _maxrss_mb()

    def cold(self) -> None:
        """Fresh processes. diffrax's argument checks (eqx.error_if) compile to Python
        callbacks, and JAX does not cache a program holding callbacks; EQX_ON_ERROR=nan
        turns them into NaN-selects, which pantojax can afford because it checks those
        arguments (save times, t0 < t1) itself before tracing."""
        self.notes["cold"] = {}
        # The first start with an empty cache is the plain cold start (plus cache writes).
        variants = [] if self.quick else [("cache", "default", {})]
        variants += [("cache, EQX_ON_ERROR=nan", "nan", {"EQX_ON_ERROR": "nan"})]
        for label, key, env in variants:
            with tempfile.TemporaryDirectory(prefix="pantojax-jax-cache-") as d:
                spec = {"duration": self.duration, "cache_dir": d}
                first = _spawn(spec, env)
                second = _spawn(spec, env)
            self.row(
                f"pantojax cold: {label}, empty",
                first["process_wall_s"],
                note=f"imports {first['import_s']:.1f} s, first sweep {first['first_s']:.1f} s,"
                f" peak RSS {first['maxrss_mb']:.0f} MB",
            )
            self.row(
                f"pantojax cold: {label}, filled (2nd start)",
                second["process_wall_s"],
                note=f"first sweep {second['first_s']:.1f} s",
            )
            self.notes["cold"][key] = {"first": first, "second": second}
            self.cold2_s = second["process_wall_s"]

    def frame_variant(self) -> None:
        doc = _spawn({"duration": self.duration, "frame": "autodiff", "repeat": 2})
        self.row(
            "pantojax warm, frame terms by nested autodiff",
            doc["warm_s"],
            note=f"the reference form of _frame (cold {doc['process_wall_s']:.1f} s)",
        )

    def numba(self) -> None:
        from benchmarks import _numpy_model as nm

        fns = nm.compile_numba()
        if fns is None:
            self.say("  numba not installed: skipping the compiled loop (pip install numba)")
            self.numba_s = None
            return
        nrhs, ndp = fns
        y0 = nm.rest_state(self.model, HEIGHT)
        ps = [nm.params(self.model, HEIGHT, AMP, f) for f in FREQS]
        t = time.perf_counter()
        ndp(nrhs, self.ts[:50], y0, ps[0], 1e-6, 1e-9, 1e-4, 400_000)
        compile_s = time.perf_counter() - t

        def run():
            return [ndp(nrhs, self.ts, y0, p, 1e-6, 1e-9, 1e-4, 400_000) for p in ps]

        sec, out = _best(run, 3)
        frame = np.stack([nm.observe(self.ts, ys, p)["yc"] - HEIGHT for (ys, _), p in zip(out, ps)])
        steps = np.array([s for _, s in out])
        self.numba_s = sec
        self.row(
            "numba Dormand-Prince 5(4) loop, rtol 1e-6",
            sec,
            self.err_mm(frame),
            f"steps sum {steps.sum()}; {sec / steps.sum() * 1e6:.2f} us per run-step;"
            f" numba compile {compile_s:.1f} s",
        )

    def scipy(self) -> None:
        from scipy.integrate import solve_ivp

        from benchmarks import _numpy_model as nm

        y0 = nm.rest_state(self.model, HEIGHT)
        picks = [5] if self.quick else [0, 9, 16]  # 6 Hz; or 1, 10 and 20 Hz
        # Scaled to 17 runs by this simulator's step counts (cost grows with steps).
        scale = float(self.steps.sum() / self.steps[picks].sum())
        self.solve_ivp_s = {}
        for method in ("RK45", "LSODA"):
            total, errs = 0.0, []
            for i in picks:
                p = nm.params(self.model, HEIGHT, AMP, FREQS[i])
                t = time.perf_counter()
                sol = solve_ivp(
                    nm.numpy_rhs(p),
                    (0.0, self.duration),
                    y0,
                    method=method,
                    t_eval=self.ts,
                    rtol=1e-6,
                    atol=1e-9,
                )
                total += time.perf_counter() - t
                yc = nm.observe(self.ts, sol.y.T, p)["yc"] - HEIGHT
                errs.append(float(np.max(np.abs(yc - self.ref_frame[i]))) * 1e3)
            self.solve_ivp_s[method] = total * scale
            freqs = ", ".join(f"{FREQS[i]:g}" for i in picks)
            self.row(
                f"scipy solve_ivp {method}, rtol 1e-6 (scaled)",
                total * scale,
                max(errs),
                f"timed {len(picks)} run(s) ({freqs} Hz, {total:.1f} s) x {scale:.2f} by steps",
            )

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

    def memory(self) -> None:
        stats = None
        try:
            stats = self.jax.devices()[0].memory_stats()
        except Exception:  # noqa: BLE001 - not every backend reports
            stats = None
        self.notes["jax_memory_stats"] = stats
        self.say(
            f"  peak RSS: {self.notes.get('maxrss_after_forward_mb', float('nan')):.0f} MB after"
            f" the forward sweeps, {_maxrss_mb():.0f} MB at the end (gradient included);"
            f" jax memory_stats: {'n/a on this backend' if not stats else stats}"
        )

    def summary(self) -> dict:
        ratios = {}
        self.say("\nratios (target in brackets)")
        if getattr(self, "solve_ivp_s", None):
            r = self.solve_ivp_s["RK45"] / self.warm_s
            ratios["vs_solve_ivp"] = r
            self.say(f"  warm vs solve_ivp RK45: {r:7.1f}x faster   [>= 100x]  {_ok(r >= 100)}")
            r2 = self.solve_ivp_s["LSODA"] / self.warm_s
            ratios["vs_lsoda"] = r2
            self.say(f"  warm vs solve_ivp LSODA: {r2:6.1f}x faster")
        if getattr(self, "numba_s", None):
            r = self.numba_s / self.warm_s
            ratios["vs_numba"] = r
            self.say(f"  warm vs numba loop: {r:11.2f}x (>1 = faster) [>= 1]  {_ok(r >= 1)}")
        if hasattr(self, "grad_ratio"):
            ratios["grad_over_forward"] = self.grad_ratio
            ok = _ok(self.grad_ratio <= 3)
            self.say(f"  grad / forward: {self.grad_ratio:15.2f}x          [<= 3x]   {ok}")
            ratios["grad_ckpt_over_forward"] = self.grad_ckpt_ratio
            ratios["jacfwd_over_forward"] = self.jacfwd_ratio
            self.say(
                f"    with a checkpoint per step: {self.grad_ckpt_ratio:.2f}x;"
                f" forward-mode 5-column Jacobian (what the fit uses): {self.jacfwd_ratio:.2f}x"
            )
        if hasattr(self, "cold2_s"):
            ratios["cold2_s"] = self.cold2_s
            ok = _ok(self.cold2_s < 10)
            self.say(f"  second cold start: {self.cold2_s:12.1f} s          [< 10 s]  {ok}")
        return {"rows": self.rows, "ratios": ratios, "notes": self.notes}


def _ok(flag: bool) -> str:
    return "met" if flag else "MISSED (see benchmarks/README.md)"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.sweep", description=__doc__.split("\n")[0]
    )
    p.add_argument("--quick", action="store_true", help="5 s runs and fewer rows (~1 minute)")
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    p.add_argument("--skip-cold", action="store_true", help="no fresh-process measurements")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        _child(json.loads(args.child))
        return 0
    t0 = time.perf_counter()
    b = Bench(args.quick)
    b.environment()
    b.say("\naccuracy reference")
    b.reference()
    b.say(f"\n{'':2}{'what':<44} {'time':>11} {'err (mm)':>11}  notes")
    b.warm()
    if not args.skip_cold:
        b.cold()
        if not args.quick:
            b.frame_variant()
    b.numba()
    b.scipy()
    b.say("\ngradient")
    b.gradient()
    if not args.quick:
        b.say("\nbatching (17 runs)")
        b.batching()
        b.say("\nscaling")
        b.scaling()
    b.say("\nsolvers (17 runs; atol = rtol / 1000)")
    b.solvers()
    b.say("\nmemory")
    b.memory()
    doc = b.summary()
    doc["total_s"] = time.perf_counter() - t0
    b.say(f"\nbenchmark took {doc['total_s']:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=2, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
