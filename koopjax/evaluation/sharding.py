"""The batch axis of a sweep, sharded over every device with :mod:`jax.sharding`.

A sweep flattens (design, ``N_T``, trial) into one *item* axis. The item index arrays are
split over a one-dimensional device mesh (axis ``"batch"``); the data and the stacked design
arrays are replicated. ``jit`` then partitions the ``vmap`` over items across devices — on
one CPU, several GPUs, or several hosts after ``jax.distributed.initialize`` — with no change
to the numerical code. Arrays are built with :func:`jax.make_array_from_callback`, which each
process fills from the (identical) host copy, so the same code is multi-host safe.

Several processes (hosts, or several processes on one host): every process runs the same
program after :func:`initialize_distributed`; the mesh then spans every process's devices,
each process computes its share of the items and :func:`gather` brings the whole result to
every process. Tested with two processes on localhost (``tests/evaluation/test_distributed.py``).

Not jittable: places arrays on devices; :func:`initialize_distributed` joins a runtime.
"""

from __future__ import annotations

from typing import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "batch"


def initialize_distributed(coordinator_address: str | None = None, num_processes: int | None = None,
                           process_id: int | None = None, *, timeout_s: int = 300) -> None:
    """Joins JAX's multi-controller runtime; call it first, before any JAX computation.

    With no arguments JAX detects SLURM, Open MPI or a TPU pod from the environment. On a
    plain host list give all three: the same ``coordinator_address`` (``"host:port"`` of
    process 0) everywhere, ``num_processes`` and each process's own ``process_id``. CPU
    devices exchange data over Gloo (TCP); GPUs use NCCL without any setting here.

    Args:
      coordinator_address: ``"host:port"`` of process 0, or None to detect.
      num_processes: total number of processes, or None to detect.
      process_id: this process's index in ``0 .. num_processes - 1``, or None to detect.
      timeout_s: seconds to wait for every process to join before raising.

    Not jittable: impure (network, global runtime state).
    """
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator_address, num_processes=num_processes,
                               process_id=process_id, initialization_timeout=int(timeout_s))


def batch_mesh(devices: Sequence | None = None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: every device of every process)."""
    devices = list(jax.devices() if devices is None else devices)
    return Mesh(np.array(devices), (BATCH_AXIS,))


def padded_size(size: int, mesh: Mesh) -> int:
    """``size`` rounded up to a multiple of the number of devices in ``mesh``."""
    k = mesh.devices.size
    return max(k, -(-size // k) * k)


def _place(host: np.ndarray, sharding: NamedSharding):
    host = np.asarray(host)
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def shard_batch(host: np.ndarray, mesh: Mesh):
    """Places ``host (B, ...)`` split along axis 0 over the mesh, padded to a device multiple.

    Padding repeats row 0 (a valid item), so padded items compute something finite; callers
    drop the rows past ``B`` (see :func:`gather`).

    Returns:
      A global ``jax.Array`` of shape ``(padded_size(B), ...)``.
    """
    host = np.asarray(host)
    size = padded_size(host.shape[0], mesh)
    if size != host.shape[0]:
        pad = np.repeat(host[:1], size - host.shape[0], axis=0)
        host = np.concatenate([host, pad], axis=0)
    spec = PartitionSpec(BATCH_AXIS, *([None] * (host.ndim - 1)))
    return _place(host, NamedSharding(mesh, spec))


def replicate(tree, mesh: Mesh):
    """Places every array leaf of ``tree`` fully replicated on the mesh."""
    sharding = NamedSharding(mesh, PartitionSpec())
    return jax.tree_util.tree_map(lambda a: _place(np.asarray(a), sharding), tree)


def gather(tree, size: int | None = None):
    """Brings (possibly non-addressable) global arrays to NumPy on every host, rows ``[:size]``."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        tree = multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[:size] if size is not None else np.asarray(a), tree)
