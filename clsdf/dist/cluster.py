"""Connecting to Dask: a local cluster of device-owning workers, or an existing scheduler.

A worker owns one OpenCL device (:class:`DevicePlugin`): the plugin opens it when the worker starts and keeps
what is expensive to make warm for the worker's lifetime: the device's compiled programs (the process-wide
program cache of hostsched/program.py), loaded scenes and mesh fields. Tasks that use the device ask for the
worker resource ``device`` (one per worker), so a worker renders one chunk at a time whatever its thread
count.

A local cluster gives each of its N worker processes an equal share of the CPU's cores through
``POCL_CPU_MAX_CU_COUNT`` (``POCL_MAX_PTHREAD_COUNT`` before PoCL 4), which PoCL reads when its platform
loads, before any task runs; each worker reports the compute units its device then has. Other CPU runtimes
(Intel's) keep every core per worker: ``--device pocl`` shares the cores. With several GPUs,
worker k takes GPU k modulo their number.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field

from distributed import WorkerPlugin

from clsdf.errors import UserError

PLUGIN = "clsdf-device"
RESOURCE = "device"
CONNECT_TIMEOUT_S = 10.0


@dataclass
class WorkerState:
    """What a worker keeps between tasks: its device and caches keyed by content."""

    device: object
    info: dict
    scenes: dict = field(default_factory=dict)
    fields: dict = field(default_factory=dict)
    renderers: dict = field(default_factory=dict)
    worker: object = None

    def log_event(self, topic: str, msg) -> None:
        """Send ``msg`` on a Dask event topic (the driver's progress bar subscribes to it)."""
        if self.worker is not None:
            self.worker.log_event(topic, msg)


def _pick_device(spec: str | None, index: int):
    """The worker's device: ``spec`` as ``--device`` would choose it, or with several GPUs and no spec (or
    ``gpu``), GPU ``index`` modulo their number."""
    import pyopencl as cl

    from hostsched.device import list_devices, shared_device

    if spec in (None, "gpu") and not os.environ.get("CLSDF_DEVICE"):
        gpus = [(p, d) for p, d, _, dev in list_devices() if dev.type & cl.device_type.GPU]
        if len(gpus) > 1:
            p, d = gpus[index % len(gpus)]
            return shared_device(f"{p}:{d}")
    return shared_device(spec)


class DevicePlugin(WorkerPlugin):
    """A Dask worker plugin that opens the worker's OpenCL device when the worker starts.

    Parameters
    ----------
    spec : device spec as ``--device`` takes it (None: the default choice)
    """

    name = PLUGIN

    def __init__(self, spec: str | None = None):
        self.spec = spec
        self.state: WorkerState | None = None

    def setup(self, worker) -> None:
        import socket

        try:
            index = int(worker.name)
        except (TypeError, ValueError):
            index = 0
        dev = _pick_device(self.spec, index)
        p = dev.profile
        info = {
            "worker": worker.address,
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "device": f"{p.name} ({p.platform})",
            "compute_units": int(dev.device.max_compute_units),
        }
        self.state = WorkerState(dev, info, worker=worker)

    def teardown(self, worker) -> None:
        self.state = None


def worker_state() -> WorkerState:
    """The calling worker's :class:`WorkerState` (inside a task)."""
    from distributed import get_worker

    return _state_of(get_worker())


def _state_of(w) -> WorkerState:
    plugin = w.plugins.get(PLUGIN)
    if plugin is None or plugin.state is None:  # a worker that joined before the plugin was registered
        plugin = DevicePlugin()
        plugin.setup(w)
        w.plugins[PLUGIN] = plugin
    return plugin.state


def task_resources(client) -> dict | None:
    """``{"device": 1}`` when the cluster's workers advertise the resource (``dask worker --resources
    device=1``; local clusters always do), else None: tasks then run one per worker thread."""
    workers = client.scheduler_info().get("workers", {})
    if workers and all(RESOURCE in (w.get("resources") or {}) for w in workers.values()):
        return {RESOURCE: 1}
    return None


@contextlib.contextmanager
def open_client(
    workers: int | None = None,
    scheduler: str | None = None,
    device: str | None = None,
    announce: bool = True,
) -> Iterator:
    """A connected :class:`distributed.Client` whose workers own a device each.

    Parameters
    ----------
    workers : start a local cluster of this many worker processes on 127.0.0.1 (one thread each)
    scheduler : connect to this scheduler (``tcp://HOST:PORT``) instead
    device : device spec for every worker (see :func:`_pick_device`)
    announce : print the dashboard's address to stderr (when the scheduler serves one)

    Raises
    ------
    UserError : both or neither given, ``workers`` < 1, or the scheduler cannot be reached
    """
    from distributed import Client, LocalCluster

    if (workers is None) == (scheduler is None):
        raise UserError("expected one of --workers N (a local cluster) or --scheduler tcp://HOST:PORT")
    cluster = None
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            reason = " ".join(str(exc).split()) or type(exc).__name__
            raise UserError(
                f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({reason}); expected the "
                "address a running 'dask scheduler' prints, e.g. tcp://10.0.0.5:8786"
            ) from None
    else:
        if workers < 1:
            raise UserError(f"--workers {workers}: expected at least 1")
        cores = max(1, (os.cpu_count() or 1) // workers)
        # PoCL 4 and later read the first, PoCL 3 (pocl-binary-distribution 3.0) the second; each worker
        # reports the compute units its device then has (worker_infos)
        env = {"POCL_CPU_MAX_CU_COUNT": str(cores), "POCL_MAX_PTHREAD_COUNT": str(cores)}
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            # a free port, on loopback: the scheduler's HTTP server runs even without the dashboard
            dashboard_address="127.0.0.1:0",
            resources={RESOURCE: 1},
            env=env,
            silence_logs=logging.ERROR,
        )
        client = Client(cluster, set_as_default=False)
        if device is None and workers > 1:
            # Local workers split this machine's cores, which only PoCL can be told (the env above); the
            # automatic choice would be Intel's runtime where installed, every worker then on every core.
            import pyopencl as cl

            from hostsched.device import list_devices

            gpu = any(
                d.type & cl.device_type.GPU and "oclgrind" not in p.name.lower()
                for *_, p, d in list_devices()
            )
            device = None if gpu else "pocl"
    try:
        client.register_plugin(DevicePlugin(device), name=PLUGIN)
        link = dashboard_link(client)
        if link and announce:
            print(f"dask dashboard: {link}", file=sys.stderr, flush=True)
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def dashboard_link(client) -> str | None:
    """The dashboard's address, or None when the scheduler serves none."""
    services = client.scheduler_info().get("services", {})
    return client.dashboard_link if "dashboard" in services else None


def worker_infos(client) -> dict:
    """Per worker: host, pid, device name and compute units (from each worker's plugin)."""

    def info(dask_worker):  # client.run passes the worker by this name
        return _state_of(dask_worker).info

    return client.run(info)
