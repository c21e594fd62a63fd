"""Self-contained CPU benchmark of a small pantograph-like ODE under diffrax.

Usage: python bench.py [--no-async] [--reps N]
Prints human-readable lines and a final JSON line starting with 'RESULT '.
"""
import json
import os
import platform
import statistics
import sys
import time

NO_ASYNC = "--no-async" in sys.argv
REPS = 3
if "--reps" in sys.argv:
    REPS = int(sys.argv[sys.argv.index("--reps") + 1])

import jax  # noqa: E402  (after reading the flags: they choose the jax configuration)

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_platforms", "cpu")
if NO_ASYNC:
    jax.config.update("jax_cpu_enable_async_dispatch", False)
import diffrax  # noqa: E402
import equinox  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import jaxlib  # noqa: E402

FREQS = jnp.array([float(f) for f in list(range(1, 15)) + [16, 18, 20]])  # 17


def link_force(z):
    """Stiffening spring: 260 - 9580 z (z<0), exp transition on [0, 1 mm], 2e5 N/m beyond."""
    a = 1e-3
    f_lin = 260.0 - 9580.0 * z
    zc = jnp.clip(z, 0.0, a)
    f_exp = 260.0 + 9580.0 * a * (jnp.exp(-zc / a) - 1.0)
    f_a = 260.0 + 9580.0 * a * (jnp.exp(-1.0) - 1.0)
    f_stop = f_a - 2e5 * (z - a)
    return jnp.where(z < 0.0, f_lin, jnp.where(z <= a, f_exp, f_stop))


def vf(t, s, args):
    th, thd, y, yd = s[0], s[1], s[2], s[3]
    k1, c1, f = args
    z = y - 2.0 * jnp.sin(th)
    fl = link_force(z)
    u = 0.01 * jnp.sin(2.0 * jnp.pi * f * t)  # sinusoidal forcing (wire)
    thdd = (-k1 * jnp.sin(th) - c1 * thd - 50.0 * jnp.tanh(thd / 0.01)
            + 3000.0 * (y - 2.0 * jnp.sin(th)) * jnp.cos(th)
            + 0.1 * fl * jnp.cos(th)) / 20.0
    ydd = (-3000.0 * (y - 2.0 * jnp.sin(th)) - 0.1 * fl + 5e4 * (u - y) - 10.0 * yd) / 5.0
    return jnp.stack([thd, thdd, yd, ydd])


Y0 = jnp.array([0.05, 0.0, 0.1, 0.0])
TS = jnp.linspace(0.0, 20.0, 10001)


def solve(k1, c1, f, t1=20.0, ts=TS):
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vf), diffrax.Tsit5(), t0=0.0, t1=t1, dt0=1e-4, y0=Y0,
        args=(k1, c1, f),
        stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-9),
        saveat=diffrax.SaveAt(ts=ts), max_steps=200000,
        adjoint=diffrax.RecursiveCheckpointAdjoint(),
    )
    return sol.ys, sol.stats["num_steps"]


K1, C1 = 500.0, 20.0
sweep = jax.jit(jax.vmap(lambda f: solve(K1, C1, f)))
single = jax.jit(lambda f: solve(K1, C1, f))
# same sweep, but sequential inside one jit (no batched while loop)
sweep_map = jax.jit(lambda fs: jax.lax.map(lambda f: solve(K1, C1, f), fs))

TS2 = jnp.linspace(0.0, 2.0, 1001)


def loss(p):
    ys, _ = solve(p[0], p[1], 5.0, t1=2.0, ts=TS2)
    return jnp.sum(ys[:, 2] ** 2)


grad = jax.jit(jax.grad(loss))


def rk4(f):
    dt = 1e-3
    args = (K1, C1, f)

    def body(i, s):
        t = i * dt
        k1_ = vf(t, s, args)
        k2_ = vf(t + dt / 2, s + dt / 2 * k1_, args)
        k3_ = vf(t + dt / 2, s + dt / 2 * k2_, args)
        k4_ = vf(t + dt, s + dt * k3_, args)
        return s + dt / 6 * (k1_ + 2 * k2_ + 2 * k3_ + k4_)

    return jax.lax.fori_loop(0, 20000, body, Y0)


rk4j = jax.jit(rk4)


WARMS = []


def timeit(fn, *a):
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*a))
    c = time.perf_counter() - t
    w = []
    for _ in range(REPS):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(*a))
        w.append(time.perf_counter() - t)
    WARMS.append(min(w))
    return c, statistics.median(w), out


res = dict(jax=jax.__version__, jaxlib=jaxlib.__version__, diffrax=diffrax.__version__,
           equinox=equinox.__version__, python=platform.python_version(),
           xla_flags=os.environ.get("XLA_FLAGS", ""), no_async=NO_ASYNC)
for name in ("optimistix", "optax", "lineax", "numpy"):
    try:
        res[name] = __import__(name).__version__
    except Exception:
        res[name] = None

c, w, (ys, n) = timeit(sweep, FREQS)
res.update(sweep_compile=c, sweep_warm=w, sweep_steps_total=int(n.sum()),
           sweep_steps_max=int(n.max()), sweep_y_end_checksum=float(jnp.sum(ys[:, -1, 2])))
print(
    f"sweep  compile {c:.2f}s warm {w:.3f}s steps total {int(n.sum())} max {int(n.max())}",
    flush=True,
)
c, w, (ysm, nm) = timeit(sweep_map, FREQS)
res.update(map_compile=c, map_warm=w, map_steps_total=int(nm.sum()),
           map_max_abs_diff_vs_vmap=float(jnp.max(jnp.abs(ysm - ys))))
print(f"lax.map sweep compile {c:.2f}s warm {w:.3f}s steps total {int(nm.sum())}", flush=True)
c, w, (ys1, n1) = timeit(single, 5.0)
res.update(single_compile=c, single_warm=w, single_steps=int(n1))
print(f"single compile {c:.2f}s warm {w:.3f}s steps {int(n1)}", flush=True)
c, w, g = timeit(grad, jnp.array([K1, C1]))
res.update(grad_compile=c, grad_warm=w, grad=[float(x) for x in g])
print(f"grad   compile {c:.2f}s warm {w:.3f}s grad {g}", flush=True)
c, w, s = timeit(rk4j, 5.0)
res.update(rk4_compile=c, rk4_warm=w, rk4_end=[float(x) for x in s])
print(f"rk4    compile {c:.2f}s warm {w:.4f}s end {s}", flush=True)
res["warm_mins"] = WARMS  # sweep, map, single, grad, rk4
print("RESULT " + json.dumps(res), flush=True)
