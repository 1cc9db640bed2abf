"""Batched simulation: vmap of `rollout`, in chunks, sharded over local devices (SPEC §4)."""

import dataclasses
import functools
import sys
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._actuation import check_sampling
from ._fast import SCALARIZE_MIN_BATCH, batch_vmap, block_per_device, compiler_options
from ._metrics import Metrics
from ._simulate import OK, SimOptions, mask_failed, prepare, rollout


class BatchResult(NamedTuple):
    """Per-member metrics (leading axis B, NumPy) and integer status (see `STATUS`).

    Metrics of members whose status is not "ok" are NaN.
    """

    metrics: Metrics
    status: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.status == OK


def broadcast_system(system, batch_size: int):
    """Gives every array leaf of ``system`` a leading batch axis of size ``batch_size``.

    Replace individual leaves afterwards, e.g.
    ``eqx.tree_at(lambda s: s.fault.t_f, broadcast_system(sys, B), t_fs)``, and
    pass ``system_axis=0`` to `simulate_batch`.
    """
    return jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (batch_size,) + jnp.shape(x)) if eqx.is_array(x) else x, system
    )


def _rollout_batch(batched, shared, index, static, q0, dq0, opts, per_device):
    """Metrics and status of every member; the system's array leaves are ``batched[j]`` or
    ``shared[j]`` as ``index`` says (`_unique_leaves`)."""

    def one(b, s, q, dq):
        leaves = [b[j] if is_batched else s[j] for is_batched, j in index]
        system = eqx.combine(jax.tree_util.tree_unflatten(static[0], leaves), static[1])
        metrics, status, _ = rollout(system, q, dq, opts)
        return metrics, status

    return batch_vmap(one, (0, None, 0, 0), per_device=per_device)(batched, shared, q0, dq0)


@functools.cache
def _compiled_rollout_batch(options: tuple):
    """`_rollout_batch` jitted with these XLA ``compiler_options`` (`_fast.compiler_options`)."""
    return eqx.filter_jit(_rollout_batch, compiler_options=dict(options))


def _constant(h):
    """Whether the (B, ...) array ``h`` is the same for every member (NaN equal to NaN)."""
    return h.ndim >= 1 and np.array_equal(h, np.broadcast_to(h[:1], h.shape), equal_nan=h.dtype.kind in "fc")


def _unique_leaves(system, system_axis):
    """(batched leaves, shared leaves, where each array leaf of ``system`` is, structure).

    Leaves equal in value (the kinematics the true arm and the nominal model share) are passed
    once: XLA then computes what depends only on them once, not once per model. Under
    ``system_axis=0`` a leaf equal for every member is passed once, unbatched (its first member):
    what depends only on such leaves is computed once per step, not once per member
    (benchmarks/PERFORMANCE.md, session 26)."""
    arrays, rest = eqx.partition(system, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(arrays)
    out, index, seen = ([], []), [], {}
    for x in leaves:
        h = np.asarray(x)
        is_batched = system_axis == 0
        if is_batched and _constant(h):  # equal for every member: its first, unbatched
            x, h, is_batched = h[0], h[0], False
        key = (is_batched, h.shape, h.dtype.str, hash(h.tobytes()))
        pool = out[0] if is_batched else out[1]
        j = next((j for j in seen.get(key, ()) if np.array_equal(np.asarray(pool[j]), h)), None)
        if j is None:
            j = len(pool)
            pool.append(x)
            seen.setdefault(key, []).append(j)
        index.append((is_batched, j))
    return out[0], out[1], tuple(index), (treedef, rest)


def _on_host(tree):
    """Every array leaf of ``tree`` as a NumPy array (`simulate_batch` cuts its chunks on the host:
    slicing device arrays costs an eager dispatch per leaf and chunk, which took 100 of the 146 ms
    of a 2-step, 4096-member 2-DOF batch in 16 chunks)."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x) if eqx.is_array(x) else x, tree)


def _take(tree, sl, pad):
    """Members ``sl`` of every (host) array leaf of ``tree``, the last one repeated ``pad`` times."""
    def f(x):
        if not eqx.is_array(x):
            return x
        x = x[sl]
        return np.concatenate([x, np.repeat(x[-1:], pad, axis=0)], axis=0) if pad else x

    return jax.tree_util.tree_map(f, tree)


#: Members per device from which a chunk is sharded over all local devices (below: one device;
#: a single trajectory runs 2× faster on one of two CPU devices than padded over both).
SHARD_MIN_BATCH = 64


def simulate_batch(
    system,
    q0,
    dq0,
    opts: SimOptions = SimOptions(),
    *,
    system_axis=None,
    chunk_size: int = 4096,
    dtype=None,
    progress: bool = False,
) -> BatchResult:
    """Simulates B trajectories and returns their metrics, without dense outputs.

    ``q0``, ``dq0``: (B, n). ``system``: one `ClosedLoop` shared by all
    members (``system_axis=None``), or one whose array leaves all carry a
    leading batch axis (``system_axis=0``, see `broadcast_system`): initial
    states, fault times and parameters, plant parameters and gains all batch
    this way. Members run ``chunk_size`` at a time (memory is bounded by the
    chunk), in equal blocks of at most `block_per_device` (n) members per device (cache-sized); a
    chunk of at least `SHARD_MIN_BATCH` members per device is sharded over all local devices.
    The last block is padded, so one compilation serves every block. Array leaves equal in value
    (the kinematics the true arm and the nominal model share) are passed once, and under
    ``system_axis=0`` a leaf equal over the whole batch unbatched (`_unique_leaves`).
    """
    system, q0, dq0 = prepare(system, q0, dq0, dtype, batched=True)
    check_sampling(system.actuation, opts.dt, adaptive=opts.adaptive)
    B = q0.shape[0]
    if system_axis not in (None, 0):
        raise ValueError(f"system_axis must be None or 0, got {system_axis!r}")
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    devices = jax.local_devices()
    cs = max(1, min(chunk_size, B))
    if cs < SHARD_MIN_BATCH * len(devices):  # too small to pay for the partitioned execution
        devices = devices[:1]
    nd = len(devices)
    blocks = -(-cs // (block_per_device(system.n, q0.dtype.itemsize) * nd))  # beyond a cache-sized block per device: equal blocks
    cs = -(-cs // (blocks * nd)) * nd
    if opts.scalarize is None:  # SIMD over members pays once each device has a few vectors' worth
        opts = dataclasses.replace(opts, scalarize=cs // nd >= SCALARIZE_MIN_BATCH)
    sharding = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch")) if nd > 1 else None

    # leaves equal in value over the whole batch (so in every chunk): one grouping, one program
    batched_all, shared, index, static = _unique_leaves(system, system_axis)
    starts = range(0, B, cs)
    whole = (len(starts), cs) == (1, B)  # one chunk, no padding: the arrays as they are
    if not whole:  # chunks cut on the host (slicing device arrays is an eager dispatch per leaf)
        q0, dq0, batched_all = _on_host((q0, dq0, batched_all))
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc="simulating", unit="chunk", file=sys.stderr)
    chunks = []
    for i in starts:
        stop = min(i + cs, B)
        pad = cs - (stop - i)
        args, batched = ((q0, dq0), batched_all) if whole else _take(((q0, dq0), batched_all), slice(i, stop), pad)
        if sharding is not None:
            args, batched = jax.device_put((args, batched), sharding)
        run = _compiled_rollout_batch(tuple(sorted(compiler_options(cs // nd).items())))
        metrics, status = run(batched, shared, index, static, *args, opts, cs // nd)
        keep = stop - i
        chunks.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[:keep], (metrics, status)))
    metrics, status = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, 0), *chunks)
    return BatchResult(mask_failed(metrics, status), status)
