"""Data parallelism over rays with ``jax.sharding``, and the multi-host launch.

The scheme is plain data parallelism: one device mesh with a single axis ``"rays"``;
parameters, optimiser state and the training ray table are replicated on every
device; the batch of rays a step samples is sharded over the axis, so every device
renders ``batch / n_devices`` rays and XLA all-reduces the gradients. The step itself
is the ordinary jitted step of :func:`frugal_jax.train.state.make_train_step`; the only
change inside a loss is that its batch is drawn by :func:`random_batch`, which gathers it and
marks it sharded (:func:`constrain_batch`)::

    mesh = ray_mesh()                                   # every device
    state = replicate(state, mesh)
    rays = replicate(rays, mesh)                        # the full table on each device

    def loss(params, key, rays, mesh):                  # mesh: hashable, hence static
        batch = random_batch(key, rays, batch_rays, mesh)
        ...

    step = make_train_step(loss, optimizer)
    state, logs = step(state, rays, mesh)               # mesh=None: the single-device step

``batch_rays`` must be divisible by the number of devices. A mesh is hashable, so it
can be passed through the step's arguments and is then a static argument of the jit.

Every training method does exactly this through its ``devices`` setting (default 1):
:func:`method_mesh` turns it into the mesh (None for one device, so the single-device
step and its compiled code are unchanged), :func:`on_mesh` replicates the ray tables
once and the state and occupancy grid before each step (they change outside the step:
grid growth, alpha masks, resume), and the method's loss constrains the rays it samples.
From the command line::

    frugal-jax train tensorf --data object --preset fast --devices 4        # or --set devices=4
    XLA_FLAGS=--xla_force_host_platform_device_count=4 frugal-jax train ...  # 4 devices on one CPU

Multi-host launch (two hosts with 8 GPUs each, 16 devices in all). Every host runs the
same command; the CLI calls :func:`distributed_init`, which reads the process layout from
the environment (or pass the same values to ``jax.distributed.initialize``)::

    # host A (process 0, reachable as hostA:12355 from host B)
    JAX_COORDINATOR_ADDRESS=hostA:12355 JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=0 \
        frugal-jax train tensorf --data scenes/lego --devices 16 --set batch_rays=8192 --out runs/lego
    # host B (process 1)
    JAX_COORDINATOR_ADDRESS=hostA:12355 JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=1 \
        frugal-jax train tensorf --data scenes/lego --devices 16 --set batch_rays=8192 --out /tmp/lego-host1

Both processes load the same data, hold the same full ray table and step in lock step;
``--devices`` counts the devices of all hosts and must divide ``batch_rays``. Every
process runs the whole command, run directory included: keep process 0's, and give the
others their own ``--out`` so that no two write into the same folder.
"""

from __future__ import annotations

import os

import equinox as eqx
import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "rays"


def ray_mesh(n_devices: int | None = None, devices=None) -> Mesh:
    """A one-axis mesh ``("rays",)`` over the first ``n_devices`` devices (default: all of them).

    Args:
        n_devices: how many devices to use; None for all.
        devices: the devices to choose from (default ``jax.devices()``, every process's devices).
    """
    devices = list(jax.devices() if devices is None else devices)
    n = len(devices) if n_devices is None else int(n_devices)
    if n < 1 or n > len(devices):
        raise ValueError(f"ray_mesh: asked for {n_devices} devices but there are {len(devices)} "
                         f"({devices[0].platform if devices else 'none'}); on the CPU, set "
                         f"XLA_FLAGS=--xla_force_host_platform_device_count=N before importing jax")
    return Mesh(np.asarray(devices[:n]), (AXIS,))


def _put(x, sharding: NamedSharding):
    """device_put that also works when the sharding spans other processes' devices (no copy when placed)."""
    if isinstance(x, jax.Array) and x.sharding.is_equivalent_to(sharding, x.ndim):
        return x
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    host = np.asarray(x)  # every process holds the same full value
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def replicate(tree, mesh: Mesh):
    """Copy every array leaf of ``tree`` (parameters, optimiser state, ray tables) to all devices of ``mesh``.

    Non-array leaves (static fields, Python numbers, callables) are returned unchanged.
    """
    sharding = NamedSharding(mesh, P())
    return jax.tree_util.tree_map(lambda x: _put(x, sharding) if eqx.is_array(x) else x, tree)


def _check_divisible(x, n: int, what: str):
    if np.ndim(x) == 0:
        raise ValueError(f"{what}: a scalar cannot be sharded over the rays axis; give arrays with a leading "
                         f"ray axis")
    if np.shape(x)[0] % n:
        raise ValueError(f"{what}: the leading size {np.shape(x)[0]} (shape {tuple(np.shape(x))}) is not "
                         f"divisible by the {n} devices of the mesh; use a multiple of {n} rays")


def shard_rays(x, mesh: Mesh):
    """Shard an array (or every array leaf of a pytree) over the mesh's devices along its leading axis.

    Raises:
        ValueError: a leading size not divisible by the number of devices.
    """
    sharding = NamedSharding(mesh, P(AXIS))
    n = mesh.shape[AXIS]

    def put(leaf):
        if not eqx.is_array_like(leaf) or isinstance(leaf, (bool, int, float, complex)):
            return leaf
        _check_divisible(leaf, n, "shard_rays")
        return _put(leaf, sharding)

    return jax.tree_util.tree_map(put, x)


def constrain_batch(batch, mesh: Mesh | None):
    """Inside a jitted step: mark every array of ``batch`` as sharded over rays (leading axis).

    ``mesh=None`` returns the batch unchanged (the single-device step). Shapes are static
    under jit, so a batch size not divisible by the device count is refused while tracing.

    Raises:
        ValueError: a leading size not divisible by the number of devices.
    """
    if mesh is None:
        return batch
    sharding = NamedSharding(mesh, P(AXIS))
    n = mesh.shape[AXIS]

    def constrain(leaf):
        if not eqx.is_array(leaf):
            return leaf
        _check_divisible(leaf, n, "constrain_batch")
        return jax.lax.with_sharding_constraint(leaf, sharding)

    return jax.tree_util.tree_map(constrain, batch)


def method_mesh(devices: int, **batches: int) -> Mesh | None:
    """The mesh of a method's ``devices`` setting; None for one device (the single-device step).

    Args:
        devices: how many devices every step's rays are spread over (all processes' together).
        **batches: name -> size of each batch of rays a step samples (e.g. ``batch_rays=4096``).

    Raises:
        ValueError: ``devices`` below 1, a batch size not divisible by ``devices``, or fewer devices
            than asked for.
    """
    devices = int(devices)
    if devices < 1:
        raise ValueError(f"devices must be at least 1, not {devices}")
    if devices == 1:
        return None
    for name, size in batches.items():
        if size % devices:
            raise ValueError(f"{name}={size} is not divisible by devices={devices}: every device renders "
                             f"{name} / devices rays; use a multiple of {devices}")
    return ray_mesh(devices)


def on_mesh(tree, mesh: Mesh | None):
    """``tree`` replicated on every device of ``mesh`` (see :func:`replicate`); unchanged when mesh is None.

    Arrays already replicated on the mesh are not copied, so calling it before every step is cheap.
    """
    return tree if mesh is None else replicate(tree, mesh)


def distributed_init(coordinator_address: str | None = None, num_processes: int | None = None,
                     process_id: int | None = None) -> dict:
    """Join a multi-host run with ``jax.distributed.initialize``; call it before any other JAX call.

    Every argument left out is read from the environment: ``JAX_COORDINATOR_ADDRESS``
    (``host:port`` of process 0), ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``. With
    fewer than two processes (or nothing set) it does nothing, so single-host scripts can
    call it unconditionally. Afterwards ``jax.devices()`` lists the devices of every
    process and :func:`ray_mesh` spans them all; each process runs the same program,
    holds the same full ray table (:func:`replicate` builds the global arrays from it)
    and the jitted step runs across hosts. Only process 0 should write run directories.

    Example: two processes on one machine (for a real cluster, replace localhost by the
    address of the host of process 0 and start one process per host)::

        export JAX_COORDINATOR_ADDRESS=localhost:12355 JAX_NUM_PROCESSES=2
        JAX_PROCESS_ID=0 python train.py &
        JAX_PROCESS_ID=1 python train.py
        wait

    where ``train.py`` starts with::

        from frugal_jax.train.sharding import distributed_init, ray_mesh
        info = distributed_init()
        mesh = ray_mesh()   # the devices of both processes

    Returns:
        dict with process_id, num_processes and initialized (whether it was started here).
    """
    address = coordinator_address or os.environ.get("JAX_COORDINATOR_ADDRESS")
    count = int(num_processes if num_processes is not None else os.environ.get("JAX_NUM_PROCESSES", "1"))
    index = int(process_id if process_id is not None else os.environ.get("JAX_PROCESS_ID", "0"))
    if count < 2:
        return {"process_id": 0, "num_processes": 1, "initialized": False}
    if not address:
        raise ValueError(f"distributed_init: {count} processes but no coordinator address; set "
                         f"JAX_COORDINATOR_ADDRESS=host:port (process 0's host) or pass coordinator_address")
    if not 0 <= index < count:
        raise ValueError(f"distributed_init: process id {index} is outside 0..{count - 1}")
    jax.distributed.initialize(coordinator_address=address, num_processes=count, process_id=index)
    return {"process_id": jax.process_index(), "num_processes": jax.process_count(), "initialized": True}


def random_batch(key, table: dict, size: int, mesh: Mesh | None = None) -> dict:
    """Inside a jitted step: ``size`` rows of every array of ``table`` (same leading length), drawn uniformly
    with replacement by ``key``, sharded over ``mesh``'s devices if any (:func:`constrain_batch`)."""
    lengths = {k: v.shape[0] for k, v in table.items()}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"random_batch needs one leading length for every array of the table, got {lengths}")
    idx = jax.random.randint(key, (size,), 0, next(iter(lengths.values())))
    return constrain_batch({k: v[idx] for k, v in table.items()}, mesh)
