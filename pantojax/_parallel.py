"""A batch of independent solves spread over every core: one XLA host device per core.

`pantojax._runtime` asks JAX for one CPU device per usable core at import. `map_spread`
runs `lax.map` over a batch with its leading axis split across those devices: `jax.pmap`
of the one-device program, so each device maps its share one item after another (the
fastest way under the classic CPU runtime), compiled once per shape.

Why this form (measured, benchmarks/README.md): the classic CPU runtime has no collectives
(a `shard_map` that slices its input inside the program aborts), so the host splits the
batch (interleaved, so a sweep sorted by frequency gives each device a similar mix of cheap
and costly runs) and gathers the results; nothing inside the program crosses devices. A
`shard_map` over inputs placed beforehand runs, but its SPMD compilation changed forward-mode
Jacobians in the 8th digit, enough to move a fit's converged values by 1e-6; `pmap` runs the
very program one device runs, bit for bit. One `jit` per device would compile once per
device. A batch is rounded up to a multiple of the devices by repeating its last item.

Only concrete (not traced) batches on a CPU backend with more than one device are spread; a
batch inside a user's `jit` or `grad` runs on one device as before.
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


def cpu_devices() -> list:
    """The host devices a batch may use (one entry: no spreading)."""
    if jax.default_backend() != "cpu":
        return jax.devices()[:1]
    return jax.devices()


def can_spread(*trees) -> bool:
    """Whether `map_spread` would use more than one device for these inputs."""
    leaves = [x for t in trees for x in jax.tree_util.tree_leaves(t)]
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return False
    return len(cpu_devices()) > 1


def layout(size: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(order, where): device d gets items d, d + n, d + 2n, ... (`order`, rounded up to a
    multiple of n by repeating the last item); item i of the batch ends up at position
    `where[i]` of the spread result."""
    per = -(-size // n)
    order = np.minimum([d + n * k for d in range(n) for k in range(per)], size - 1)
    i = np.arange(size)
    where = (i % n) * per + i // n
    return order, where


def _local(one, batched, shared):
    """lax.map of `one(item, shared)` over the array leaves of `batched` (exactly what one
    device runs); its other leaves (e.g. a plain float in an effect) go to every item as
    they are."""
    dynamic, static = eqx.partition(batched, eqx.is_array)
    return jax.lax.map(lambda b: one(eqx.combine(b, static), shared), dynamic)


class _Static:
    """The non-array part of a pytree as a hashable compilation key."""

    def __init__(self, tree):
        self.tree = tree
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        self.key = (treedef, tuple(leaves))

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, _Static) and self.key == other.key


@functools.cache
def _pmapped(one, n: int, st_b: _Static, st_s: _Static):
    def body(db, ds):
        return _local(one, eqx.combine(db, st_b.tree), eqx.combine(ds, st_s.tree))

    return jax.pmap(body, in_axes=(0, None), devices=cpu_devices()[:n])


def map_spread(one, batched, shared, *, devices: int | None = None):
    """`lax.map(lambda b: one(b, shared), batched)` with the batch spread over the host's
    devices; the results (numpy-backed jax arrays on the default device) in batch order.

    Arguments:
        one: a module-level function (it is part of the compilation key) of one item and the
            shared inputs, returning a pytree of arrays.
        batched: a pytree whose array leaves share a leading batch axis (concrete values).
        shared: a pytree every item sees (arrays are copied to every device).
        devices: at most this many devices (default: all of `cpu_devices()`).
    """
    size = int(jax.tree_util.tree_leaves(eqx.filter(batched, eqx.is_array))[0].shape[0])
    n = max(1, min(len(cpu_devices()), size, devices or size))
    order, where = layout(size, n)
    dyn_b, st_b = eqx.partition(batched, eqx.is_array)
    dyn_s, st_s = eqx.partition(shared, eqx.is_array)

    def split(x):
        x = np.asarray(x)[order]
        return x.reshape(n, x.shape[0] // n, *x.shape[1:])

    dyn_b = jax.tree_util.tree_map(split, dyn_b)
    dyn_s = jax.tree_util.tree_map(np.asarray, dyn_s)
    out = _pmapped(one, n, _Static(st_b), _Static(st_s))(dyn_b, dyn_s)

    def gather(x):
        x = np.asarray(x)
        return jnp.asarray(x.reshape(x.shape[0] * x.shape[1], *x.shape[2:])[where])

    return jax.tree_util.tree_map(gather, out)
