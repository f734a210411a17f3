"""Choosing the OpenCL device, without ever prompting.

Order (DESIGN.md §4): an explicit spec (``--device``), then ``CLSDF_DEVICE``, then PyOpenCL's ``PYOPENCL_CTX``,
then the first GPU of any platform (not the Oclgrind simulator, which calls itself a GPU), then PoCL (the embedded default from ``pocl-binary-distribution``), then any
CPU device.

A device spec is one of:

- ``PLATFORM:DEVICE`` indices, as ``clsdf devices`` prints them (``0:0``), or just ``PLATFORM`` (its first device);
- a kind: ``gpu``, ``cpu``, ``accelerator``;
- a name: ``pocl``, ``oclgrind``, ``nvidia``, … matched case-insensitively against platform and device names.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import pyopencl as cl


class DeviceError(ValueError):
    """A device spec matched nothing; the message lists what exists."""


@dataclass(frozen=True)
class DeviceProfile:
    """What the kernels need to know about a device to pick their form.

    ``packet`` is how many rays one work-item traces: 16 on CPU devices (PoCL only vectorizes explicit
    packets, see shared/notes/pocl-packets.md), 1 on GPUs.
    """

    name: str
    platform: str
    is_cpu: bool
    is_pocl: bool
    is_oclgrind: bool
    packet: int
    int64_atomics: bool
    max_work_group: int
    global_mem: int
    max_alloc: int


def _kind_name(dev: cl.Device) -> str:
    t = dev.type
    if t & cl.device_type.GPU:
        return "gpu"
    if t & cl.device_type.CPU:
        return "cpu"
    if t & cl.device_type.ACCELERATOR:
        return "accelerator"
    return "other"


def list_devices() -> list[tuple[int, int, cl.Platform, cl.Device]]:
    """All (platform index, device index, platform, device) tuples; empty when no ICD is installed."""
    out = []
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        return out
    for pi, plat in enumerate(platforms):
        try:
            devs = plat.get_devices()
        except cl.Error:
            continue
        for di, dev in enumerate(devs):
            out.append((pi, di, plat, dev))
    return out


def _describe(entries) -> str:
    if not entries:
        return "no OpenCL devices found (install the 'pocl' extra: pip install 'clsdf[pocl]')"
    return ", ".join(f"{pi}:{di} {dev.name.strip()} ({plat.name.strip()})" for pi, di, plat, dev in entries)


def _match(spec: str, entries, source: str) -> cl.Device:
    s = spec.strip()
    if not s:
        raise DeviceError(f"{source}: empty device spec; expected PLATFORM:DEVICE, gpu, cpu or a name")
    parts = s.split(":")
    if all(p.isdigit() for p in parts if p) and len(parts) <= 2 and parts[0]:
        pi = int(parts[0])
        di = int(parts[1]) if len(parts) == 2 and parts[1] else 0
        for epi, edi, _plat, dev in entries:
            if epi == pi and edi == di:
                return dev
        raise DeviceError(f"{source}: device '{s}' does not exist; available: {_describe(entries)}")
    low = s.lower()
    if low in ("gpu", "cpu", "accelerator"):
        for _pi, _di, _plat, dev in entries:
            if _kind_name(dev) == low:
                return dev
        raise DeviceError(f"{source}: no {low} device; available: {_describe(entries)}")
    names = {"pocl": "portable computing language"}
    needle = names.get(low, low)
    for _pi, _di, plat, dev in entries:
        if needle in plat.name.lower() or needle in dev.name.lower() or low in plat.vendor.lower():
            return dev
    raise DeviceError(
        f"{source}: device '{s}' matches nothing; expected PLATFORM:DEVICE, gpu, cpu or a name; "
        f"available: {_describe(entries)}"
    )


def select_device(spec: str | None = None) -> cl.Device:
    """Pick a device by the order in the module docstring. Raises :class:`DeviceError`, never prompts."""
    entries = list_devices()
    if spec:
        return _match(spec, entries, "--device")
    env = os.environ.get("CLSDF_DEVICE")
    if env:
        return _match(env, entries, "CLSDF_DEVICE")
    env = os.environ.get("PYOPENCL_CTX")
    if env:
        return _match(env, entries, "PYOPENCL_CTX")
    if not entries:
        raise DeviceError(_describe(entries))
    # Oclgrind reports itself as a GPU; it is a simulator, chosen only by name.
    for _pi, _di, plat, dev in entries:
        if dev.type & cl.device_type.GPU and not _is_simulator(plat):
            return dev
    for _pi, _di, plat, dev in entries:
        if "portable computing language" in plat.name.lower():
            return dev
    for _pi, _di, plat, dev in entries:
        if dev.type & cl.device_type.CPU and not _is_simulator(plat):
            return dev
    return entries[0][3]


def _is_simulator(plat: cl.Platform) -> bool:
    return "oclgrind" in plat.name.lower()


def profile_of(dev: cl.Device, packet: int | None = None) -> DeviceProfile:
    """The device profile; ``packet`` overrides the rays-per-work-item choice (1 or 16)."""
    plat = dev.platform.name.strip()
    is_cpu = bool(dev.type & cl.device_type.CPU)
    is_oclgrind = "oclgrind" in plat.lower()
    exts = dev.extensions.split()
    if packet is None:
        env = os.environ.get("CLSDF_PACKET")
        packet = int(env) if env else (16 if is_cpu and not is_oclgrind else 1)
    if packet not in (1, 4, 8, 16):
        raise DeviceError(f"CLSDF_PACKET: {packet} is not a packet width; expected one of 1, 4, 8, 16")
    return DeviceProfile(
        name=dev.name.strip(),
        platform=plat,
        is_cpu=is_cpu,
        is_pocl="portable computing language" in plat.lower(),
        is_oclgrind=is_oclgrind,
        packet=packet,
        int64_atomics="cl_khr_int64_extended_atomics" in exts,
        max_work_group=int(dev.max_work_group_size),
        global_mem=int(dev.global_mem_size),
        max_alloc=int(dev.max_mem_alloc_size),
    )


class Device:
    """A context and an in-order profiling queue on one device, with its profile."""

    def __init__(self, spec: str | None = None, packet: int | None = None):
        self.device = select_device(spec)
        self.profile = profile_of(self.device, packet)
        self.context = cl.Context([self.device])
        self.queue = cl.CommandQueue(self.context, properties=cl.command_queue_properties.PROFILING_ENABLE)

    def __repr__(self) -> str:
        return f"Device({self.profile.name!r} on {self.profile.platform!r}, packet={self.profile.packet})"


_shared: dict[tuple, Device] = {}


def shared_device(spec: str | None = None, packet: int | None = None) -> Device:
    """One :class:`Device` per (spec, environment, packet) for the process, so programs are built once."""
    key = (
        spec,
        os.environ.get("CLSDF_DEVICE"),
        os.environ.get("PYOPENCL_CTX"),
        packet,
        os.environ.get("CLSDF_PACKET"),
    )
    dev = _shared.get(key)
    if dev is None:
        dev = _shared[key] = Device(spec, packet)
    return dev


def devices_table(spec: str | None = None) -> str:
    """Human-readable list of every platform and device, the one :func:`select_device` picks marked ``*``."""
    entries = list_devices()
    try:
        chosen = select_device(spec)
    except DeviceError:
        chosen = None
    lines = []
    for pi, di, plat, dev in entries:
        mark = "*" if chosen is not None and dev.int_ptr == chosen.int_ptr else " "
        mem = dev.global_mem_size / 2**30
        lines.append(
            f"{mark} {pi}:{di}  {_kind_name(dev):4s}  {dev.name.strip()}  [{plat.name.strip()}, "
            f"{plat.version.strip()}]  {dev.max_compute_units} CU, {mem:.1f} GiB"
        )
    if not entries:
        lines.append(_describe(entries))
    return "\n".join(lines)
