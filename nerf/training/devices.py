"""Data-parallel training over every local device, and over hosts with ``jax.distributed``.

The layout is the simplest that scales a NeRF step: the rays of a step are split
across devices (a 1-D mesh with the axis ``"rays"``), and everything else, the
parameters, the optimiser state and the training images, is replicated. Each
device samples, renders and differentiates its share of the rays; XLA's
partitioner inserts the one all-reduce of the gradients (a mean over rays is a
sum over shards). Because the ray indices come from one counter-based PRNG draw
(``jax_threefry_partitionable``), a sharded step draws exactly the rays a
one-device step draws, so the two follow the same loss curve up to the order of
floating-point sums.

Multi-host: call :func:`initialize_distributed` (``rawnerf-train --distributed``)
on every host before anything else touches JAX; on a managed cluster (SLURM, TPU
pods, GKE) ``jax.distributed.initialize()`` finds the coordinator itself, else set
``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``. The mesh
then spans ``jax.devices()`` (all hosts' devices) and every host must run the same
command on the same dataset. Each process runs the same loop and writes the same
(atomically replaced) checkpoints, so give each host its own ``--output`` or accept
that they overwrite one another with identical files. This path is documented, not
tested: the project's machines have one host.

On one CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` splits the host
into two devices: that is how the tests check that sharding changes nothing.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

RAY_AXIS = "rays"


def data_parallel_mesh(devices: list[Any] | None = None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: all of them, every host's) with the axis ``"rays"``."""
    devs = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devs), (RAY_AXIS,))


def ray_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis (rays) split over the mesh."""
    return NamedSharding(mesh, PartitionSpec(RAY_AXIS))


def replicate(tree: Any, mesh: Mesh) -> Any:
    """Every leaf of ``tree`` copied whole to every device of the mesh."""
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec()))


def check_divisible(rays_per_step: int, mesh: Mesh) -> None:
    """Raises ValueError unless the rays of a step split evenly over the mesh."""
    n = mesh.devices.size
    if rays_per_step % n:
        raise ValueError(f"{rays_per_step} rays a step do not split over {n} devices; use a multiple of {n}")


def initialize_distributed() -> None:
    """Joins this process to a multi-host run (see the module docstring); call it first."""
    jax.distributed.initialize()
