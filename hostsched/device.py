"""Choosing the OpenCL device, without ever prompting.

Order: an explicit spec (``--device``), then ``CLSDF_DEVICE``, then PyOpenCL's ``PYOPENCL_CTX``, then the
first GPU of any platform (not the Oclgrind simulator, which calls itself a GPU), then Intel's OpenCL CPU
runtime where it is installed (``clsdf[intel]``), then PoCL (the embedded default from
``pocl-binary-distribution`` that every install has), then any other CPU device, then whatever there is.

Intel's runtime comes before PoCL because it was faster at every level measured on a quiet 2-core AVX2 EPYC
(``python -m perf.realtime``, same run: the room at the default level 49.7 against 58.8 ms at 640x360, 5.1
against 6.6 ms at 160x90; perf/README.md, "CPUs and implementations"); installing it is the user's choice,
and loading it costs each process about 125 MB. PoCL stays what every install has; ``--device pocl`` picks it.

Intel's runtime is found without an ICD file written by hand (:func:`register_optional_icds`).

A device spec is one of:

- ``PLATFORM:DEVICE`` indices, as ``clsdf devices`` prints them (``0:0``), or just ``PLATFORM`` (its first device);
- a kind: ``gpu``, ``cpu``, ``accelerator``;
- a name: ``pocl``, ``oclgrind``, ``nvidia``, … matched case-insensitively against platform and device names.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass

import pyopencl as cl


class DeviceError(ValueError):
    """A device spec matched nothing; the message lists what exists."""


@dataclass(frozen=True)
class DeviceProfile:
    """What the kernels need to know about a device to pick their form (decided by :func:`decide`).

    ``packet`` is how many rays one work-item traces; ``builtins`` whether x86 clang builtins replace the
    built-ins that PoCL's wheel calls out of line (platform.h ``CLSDF_BUILTINS``); ``local_packet`` and
    ``local_scalar`` are the 2-D work-group shapes of the packet and one-ray forms; ``why`` says in words
    what decided each, for ``clsdf devices --verbose`` and the build log.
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
    impl: str = "other"
    builtins: int = 0
    permute: int = 0
    cull_lanes: int = 1
    upsample_packet: int = 0  # the upsampling's packet form's width (0: ``packet``)
    vector_width: int = 1
    local_packet: tuple[int, int] = (4, 4)
    local_scalar: tuple[int, int] = (8, 8)
    why: str = ""

    def local(self, pw: int) -> tuple[int, int]:
        """The 2-D work-group shape for a stage built with ``pw`` rays per work-item."""
        return self.local_packet if pw > 1 else self.local_scalar


@dataclass(frozen=True)
class DeviceInfo:
    """What a device reports, as far as the profile decisions read it; recordable as JSON.

    Built from a live device (:meth:`from_cl`) or from a recorded description (:meth:`from_dict`, the
    format of ``tests/data/devices/*.json`` and of ``clsdf devices --json``), so the decisions can be tested
    for CPUs and implementations that the test machine does not have.
    """

    platform: str
    platform_version: str
    device: str
    version: str
    kind: str  # gpu, cpu, accelerator, other
    vendor: str = ""
    driver_version: str = ""
    compute_units: int = 1
    max_work_group_size: int = 256
    native_vector_width_float: int = 1
    preferred_vector_width_float: int = 1
    native_vector_width_int: int = 0  # 0: not recorded
    extensions: tuple[str, ...] = ()
    global_mem_size: int = 0
    max_mem_alloc_size: int = 0
    # The x86 vector ISA its compiler targets (:func:`target_isa`: "sse2", "avx", "avx2", "avx512f"), where
    # that was read; () where it was not (other implementations, older recordings).
    target_isa: tuple[str, ...] = ()
    # The CPU name its compiler targets where that is not the CPU itself: PoCL's LLVM CPU (its HSTR), or the
    # one ``CL_CONFIG_CPU_TARGET_ARCH`` gives Intel's runtime; "" where neither says.
    target_cpu: str = ""

    @classmethod
    def from_cl(cls, dev: cl.Device) -> DeviceInfo:
        plat = dev.platform
        return cls(
            platform=plat.name.strip(),
            platform_version=plat.version.strip(),
            device=dev.name.strip(),
            version=dev.version.strip(),
            kind=_kind_name(dev),
            vendor=plat.vendor.strip(),
            driver_version=dev.driver_version.strip(),
            compute_units=int(dev.max_compute_units),
            max_work_group_size=int(dev.max_work_group_size),
            native_vector_width_float=int(dev.native_vector_width_float),
            preferred_vector_width_float=int(dev.preferred_vector_width_float),
            native_vector_width_int=int(dev.native_vector_width_int),
            extensions=tuple(dev.extensions.split()),
            global_mem_size=int(dev.global_mem_size),
            max_mem_alloc_size=int(dev.max_mem_alloc_size),
            target_isa=target_isa(dev),
            target_cpu=target_cpu(dev),
        )

    @classmethod
    def from_dict(cls, d: dict) -> DeviceInfo:
        """A recorded description; ``kind`` may be absent in older recordings (then read from the names)."""
        kind = d.get("kind") or d.get("type")
        if not kind:
            kind = (
                "cpu"
                if ("pthread" in d["device"].lower() or "intel(r) opencl" == d["platform"].lower())
                else "gpu"
            )
        return cls(
            platform=d["platform"],
            platform_version=d.get("platform_version", ""),
            device=d["device"],
            version=d.get("version", ""),
            kind=str(kind).lower(),
            vendor=d.get("vendor", ""),
            driver_version=d.get("driver_version", ""),
            compute_units=int(d.get("compute_units", 1)),
            max_work_group_size=int(d.get("max_work_group_size", 256)),
            native_vector_width_float=int(d.get("native_vector_width_float", 1)),
            preferred_vector_width_float=int(d.get("preferred_vector_width_float", 1)),
            native_vector_width_int=int(d.get("native_vector_width_int", 0)),
            extensions=tuple(d.get("extensions", ())),
            global_mem_size=int(d.get("global_mem_size", 0)),
            max_mem_alloc_size=int(d.get("max_mem_alloc_size", 0)),
            target_isa=tuple(d.get("target_isa", ())),
            target_cpu=str(d.get("target_cpu", "")),
        )

    def as_dict(self) -> dict:
        d = asdict(self)
        d["extensions"] = list(self.extensions)
        d["target_isa"] = list(self.target_isa)
        return d


def implementation(info: DeviceInfo) -> str:
    """``pocl``, ``intel`` (Intel's OpenCL runtimes), ``oclgrind``, ``nvidia``, ``amd`` or ``other``."""
    plat = info.platform.lower()
    if "oclgrind" in plat:
        return "oclgrind"
    if "portable computing language" in plat or plat == "pocl":
        return "pocl"
    if "intel" in plat:
        return "intel"
    if "nvidia" in plat or "nvidia" in info.vendor.lower():
        return "nvidia"
    if "amd" in plat or "advanced micro devices" in info.vendor.lower():
        return "amd"
    return "other"


def _x86_version(version: str) -> bool:
    # PoCL's device version carries its target triple (HSTR: pthread-x86_64-unknown-linux-gnu-znver3).
    return "x86_64" in version or "i686" in version


def _x86(info: DeviceInfo) -> bool:
    return _x86_version(info.version)


def _hstr_cpu(version: str) -> str:
    """The LLVM CPU name in PoCL's device version (``HSTR: pthread-x86_64-unknown-linux-gnu-znver3``), or ''."""
    hstr = version.partition("HSTR:")[2].strip()
    return hstr.rsplit("-", 1)[-1] if hstr.count("-") >= 3 else ""


def _llvm_cpu(info: DeviceInfo) -> str:
    """The CPU name the compiler targets: as recorded, else PoCL's LLVM CPU from its HSTR, or ''."""
    return info.target_cpu or _hstr_cpu(info.version)


# The x86 ISA macros clang predefines for the CPU it targets, in the order the probe's bits give them.
_ISA_MACROS = (("sse2", "__SSE2__"), ("avx", "__AVX__"), ("avx2", "__AVX2__"), ("avx512f", "__AVX512F__"))
_ISA_PROBE = (
    "__kernel void clsdf_isa(__global int *out) {\n    int v = 0;\n"
    + "".join(f"#ifdef {m}\n    v |= {1 << i};\n#endif\n" for i, (_n, m) in enumerate(_ISA_MACROS))
    + "    out[0] = v;\n}\n"
)
_isa_cache: dict[tuple[str, ...], tuple[str, ...]] = {}


# Intel's CPU runtime compiles for the CPU it runs on unless ``CL_CONFIG_CPU_TARGET_ARCH`` (the environment,
# else the ``cl.cfg`` beside its library; "auto" there) names another. Its device still reports the CPU's own
# widths, so the name is what says the width of its code. These are the names its cl.cfg lists and that it
# took on a Zen 4 EPYC (AVX-512); others it refuses: the context fails with DEVICE_NOT_AVAILABLE (haswell,
# x86-64-v3, skylake-avx512, core-avx512, znver3, and an empty value all did).
INTEL_ARCHS: dict[str, tuple[str, ...]] = {
    "corei7": ("sse2",),
    "corei7-avx": ("sse2", "avx"),
    "core-avx2": ("sse2", "avx", "avx2"),
    **{
        n: ("sse2", "avx", "avx2", "avx512f")
        for n in ("skx", "cascadelake", "icelake-client", "icelake-server", "sapphirerapids", "graniterapids")
    },
}
INTEL_ARCH_VAR = "CL_CONFIG_CPU_TARGET_ARCH"


def intel_target_arch(lib: str | None = None) -> tuple[str, str]:
    """(the CPU name Intel's runtime is told to compile for, where that was said), ``("auto", "")`` if not.

    The environment first, as the runtime reads it, then the ``cl.cfg`` beside ``libintelocl.so``.
    """
    env = os.environ.get(INTEL_ARCH_VAR)
    if env is not None:
        return env.strip(), "the environment"
    lib = lib or _icd_state.get("intel") or intel_library()
    if lib:
        cfg = os.path.join(os.path.dirname(lib), "cl.cfg")
        try:
            with open(cfg, encoding="utf-8", errors="replace") as f:
                for line in f:
                    key, eq, value = line.partition("=")
                    if eq and key.strip() == INTEL_ARCH_VAR:
                        return value.strip(), cfg
        except OSError:
            pass
    return "auto", ""


def _is_intel_cpu(dev: cl.Device) -> bool:
    return dev.platform.name.strip().lower() == "intel(r) opencl" and bool(dev.type & cl.device_type.CPU)


def target_cpu(dev: cl.Device) -> str:
    """The CPU name ``dev``'s compiler targets, where a name says it: PoCL's LLVM CPU from its HSTR, the
    ``CL_CONFIG_CPU_TARGET_ARCH`` that Intel's runtime compiles for (not "auto"); "" elsewhere."""
    if _is_intel_cpu(dev):
        arch = intel_target_arch()[0]
        return "" if arch == "auto" else arch
    if "portable computing language" in dev.platform.name.lower() and _x86_version(dev.version):
        return _hstr_cpu(dev.version)
    return ""


def target_isa(dev: cl.Device) -> tuple[str, ...]:
    """The x86 vector ISA that ``dev``'s compiler targets, where that differs from what it reports; () elsewhere.

    Intel's runtime: the ISA of the CPU that ``CL_CONFIG_CPU_TARGET_ARCH`` names (:data:`INTEL_ARCHS`; () at
    "auto", its default, where it compiles for the CPU it reports). Told ``core-avx2`` on a Zen 4 EPYC, it
    reports 16 floats a register and emits AVX2 code (its dumped assembly: ymm registers, no zmm).

    PoCL reports ``native_vector_width_float`` from the CPU's own cpuid, but compiles for the LLVM CPU name
    in its HSTR, and an LLVM older than the CPU knows less of it: the wheel's PoCL 3.0 (LLVM 14) on an AMD
    EPYC of the Zen 4 generation reports 16 floats (AVX-512) and compiles for ``znver3`` (AVX2), where a
    float16 packet is two registers and AVX-512's sqrt builtin does not build. So the probe builds one
    work-item that reports the ISA macros clang defines, and runs it: once per device and process (its
    build is PoCL-cached, and silent). Intel's runtime and the GPUs define none of these macros and pick
    their own code paths; they are not probed.
    """
    if _is_intel_cpu(dev):
        return INTEL_ARCHS.get(intel_target_arch()[0], ())
    plat = dev.platform
    if "portable computing language" not in plat.name.lower() or not dev.type & cl.device_type.CPU:
        return ()
    if not _x86_version(dev.version):
        return ()
    key = (plat.name, dev.name, dev.version, dev.driver_version)
    if key in _isa_cache:
        return _isa_cache[key]
    import numpy as np

    from hostsched.quiet import build_quietly

    ctx = cl.Context([dev])
    prg = cl.Program(ctx, _ISA_PROBE)
    _printed, err = build_quietly(prg, [])
    isa: tuple[str, ...] = ()
    if err is None:
        q = cl.CommandQueue(ctx)
        out = np.zeros(1, np.int32)
        buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
        prg.clsdf_isa(q, (1,), None, buf)
        cl.enqueue_copy(q, out, buf)
        q.finish()
        isa = tuple(n for i, (n, _m) in enumerate(_ISA_MACROS) if int(out[0]) >> i & 1)
    _isa_cache[key] = isa
    return isa


def isa_float_width(isa: tuple[str, ...]) -> int:
    """Floats in one vector register of the ISA: 16 (AVX-512), 8 (AVX), 4 (SSE2); 0 when not known."""
    return 16 if "avx512f" in isa else 8 if "avx" in isa else 4 if "sse2" in isa else 0


def fit_work_group(shape: tuple[int, int], max_size: int) -> tuple[int, int]:
    """A 2-D work-group shape halved, the longer side first, until it holds at most ``max_size`` items."""
    x, y = shape
    while x * y > max_size:
        if y >= x:
            y //= 2
        else:
            x //= 2
    return max(1, x), max(1, y)


def decide(info: DeviceInfo, packet: int | None = None) -> DeviceProfile:
    """The device profile: every decision the kernels' form depends on, from what the device reports.

    - Packet width: one ray per work-item on GPUs and on Oclgrind (a simulator, where the scalar form is the
      one to check). On CPU devices, an explicit packet of ``native_vector_width_float`` rays (clamped to
      4..16): a packet is one SIMD register of floats, so 8 with AVX2 and 16 with AVX-512. PoCL vectorizes
      only explicit packets (kernels/include/platform.h); Intel's runtime vectorizes across
      work-items itself, yet traced fastest with explicit packets too. Scene A against Dr.Jit on the
      2-core AVX2 EPYC (perf/README.md, "CPUs and implementations", loaded machine, same-round ratios):
      PoCL p8 1.02-1.07x, p16 1.27-1.55x, p1 6.7-8.4x; Intel p8 0.87-1.02x, p16 0.96-1.06x, p1 1.25-1.35x.
      On a 2-core Zen 4 EPYC (AVX-512, 16 floats reported by both): Intel p16 0.80x, p8 0.95-0.98x; PoCL,
      whose compiler targets AVX2 there, p8 0.88-1.00x ("Session 14").
      A float16 packet on an AVX2 CPU is two registers, split at every call clang does not inline (its
      -Wpsabi note). The width is the code's: the device's, capped by the ISA its compiler targets where
      that differs (:func:`target_isa`: PoCL's LLVM CPU, Intel's ``CL_CONFIG_CPU_TARGET_ARCH``). Intel told
      ``core-avx2`` on the Zen 4 EPYC took packet 8 like an AVX2 CPU; its p16 read 0.95-1.02x of p8 on the
      room there, and scene A preferred p8 on the AVX2 EPYC (perf/README.md, "Session 18").
    - Built-ins (``CLSDF_BUILTINS``): only on PoCL for x86, whose wheel calls sqrt, floor and conversions out
      of line; the sqrt builtins need a register that holds the packet: AVX (8 floats) for p8, AVX-512
      (16 floats) for p16. ``native_vector_width_float`` is the device's word for that width, capped by the
      ISA its compiler targets where that was read (:func:`target_isa`: PoCL 3.0's LLVM 14 compiles for
      ``znver3``, AVX2, on a Zen 4 EPYC that reports 16 floats).
    - Permutes (``permute``): at p8 with 256-bit integer vectors (AVX2, which PoCL and Intel report as
      ``native_vector_width_int`` 8; AVX alone reports 4), the bilateral upsampling picks a packet's taps from
      a 4x4 window of samples (hostsched/stages/upsample.py): on PoCL with the builtins' AVX2 permute (its
      shuffle() is an out-of-line call, slower than per-lane loads), on Intel with shuffle() of float8,
      which its compiler makes a permute. The room's upsampling here: PoCL 0.69x, Intel 0.78x. Intel at
      packet 16 runs the upsampling at 8 for them (``upsample_packet``; Zen 4 EPYC: 0.857x, frame 0.984x).
    - Light lists (``cull_lanes``): light_cull.cl tests the objects against a cell's segment eight at a time
      in float8 lanes on PoCL's CPU devices, which leave a one-cell work-item's loop scalar, and on Intel's
      where it vectorizes across 16 work-items (AVX-512); one at a time elsewhere: at 8 floats a register
      Intel's own vectorization across work-items beat the float8 form, and on GPUs work-items are the lanes.
      The room at 640x360, same run: light_cull 0.75x on PoCL (2.41 -> 1.82 ms) and 1.21x on Intel (1.53 ->
      1.87 ms) on the AVX2 EPYC; 0.71-0.73x on Intel at 16 floats on a Zen 4 EPYC (2.56 -> 1.87 ms; an AVX-512
      Xeon takes the same form by its width, not measured); the lists are the same bytes either way.
    - Local sizes: packets in 4x4 work-groups (16 packets, the tile list's 8x8 pixels at p4 and more),
      one ray per work-item in 8x8; both clamped to the device's ``max_work_group_size``. Measured per
      implementation (``python -m perf.local_sizes``, the room at 640x360, p8, same run): no other shape of
      1x1 to 8x8 is faster by more than the run's spread on PoCL or Intel (0.98-1.04x of 4x4's frame), so
      one shape serves both.

    ``packet`` (or ``CLSDF_PACKET``) overrides the width; the built-in choice then follows the width.
    """
    impl = implementation(info)
    is_cpu = info.kind == "cpu"
    why = []
    if packet is None:
        env = os.environ.get("CLSDF_PACKET")
        if env:
            try:
                packet = int(env)
            except ValueError:
                raise DeviceError(
                    f"CLSDF_PACKET: '{env}' is not a packet width; expected one of 1, 4, 8, 16"
                ) from None
            why.append(f"packet {packet} from CLSDF_PACKET")
    else:
        why.append(f"packet {packet} asked for")
    native = max(1, info.native_vector_width_float)
    width = native
    isa_width = isa_float_width(info.target_isa)
    if impl == "intel" and is_cpu and isa_width > native:
        # Told a CPU with wider registers than this one reports (skx on an AVX2 CPU): its code would stop at the
        # first instruction this CPU lacks, a signal that no error message follows.
        fits = ", ".join(n for n, isa in INTEL_ARCHS.items() if isa_float_width(isa) <= native)
        raise DeviceError(
            f"{INTEL_ARCH_VAR}={info.target_cpu or '?'}: Intel's runtime would compile for {isa_width} floats a"
            f" register ({info.target_isa[-1].upper()}), but {info.device} reports {native}: its code would"
            f" not run there; expected auto or one of {fits}"
        )
    # The compiler targets less than the CPU reports (PoCL's LLVM older than the CPU, Intel's runtime told
    # another CPU): its width is the width.
    narrow = 0 < isa_width < native
    if narrow:
        compiler = f"{_llvm_cpu(info) or 'a CPU it knows'} ({info.target_isa[-1].upper()}"
        why.append(
            f"native_vector_width_float {native}, but the compiler targets {compiler}): {isa_width} floats a register"
        )
        width = isa_width
    if packet is None:
        if is_cpu and impl != "oclgrind":
            packet = 16 if width >= 16 else 8 if width >= 8 else 4
            why.append(f"packet {packet}: CPU with {width} floats a register")
        else:
            packet = 1
            why.append("packet 1: " + ("a simulator" if impl == "oclgrind" else f"{info.kind} device"))
    if packet not in (1, 4, 8, 16):
        raise DeviceError(f"CLSDF_PACKET: {packet} is not a packet width; expected one of 1, 4, 8, 16")
    if impl == "pocl" and narrow and packet > isa_width:
        # PoCL picks its built-in library by the CPU's cpuid (AVX-512 here) and compiles for its LLVM's CPU
        # name (AVX2): the library's float16 sqrt then aborts the process in LLVM's instruction selection
        # ("Cannot select: fsqrt", PoCL 3.0 / LLVM 14 on a Zen 4 EPYC). Refused here, in one line.
        fits = ", ".join(str(w) for w in (1, 4, 8, 16) if w <= isa_width)
        source = "CLSDF_PACKET" if any("CLSDF_PACKET" in w for w in why) else "trace.packet"
        raise DeviceError(
            f"{source} {packet}: {info.device} reports {native} floats a register, but PoCL compiles for"
            f" {compiler}, {isa_width} floats), where packets wider than that abort in its"
            f" LLVM; expected one of {fits} or none (the profile's choice)"
        )
    builtins = int(impl == "pocl" and is_cpu and _x86(info) and packet in (8, 16) and width >= packet)
    if impl == "pocl" and is_cpu and packet in (8, 16):
        why.append(
            "x86 builtins on"
            if builtins
            else f"portable built-ins: {'not x86' if not _x86(info) else f'{packet} lanes exceed the native {width}'}"
        )
    # The upsampling's packet form runs at 8 where 16 would leave its permutes out: on Intel's runtime, whose
    # shuffle() is a permute at float8 (the Zen 4 EPYC at 16 floats: upsample 0.857x, frame 0.984x, the same
    # pixels). PoCL at 16 (an AVX-512 CPU that its LLVM knows) was not measured here: it keeps its packet.
    up_packet = 8 if impl == "intel" and packet == 16 and info.native_vector_width_int >= 8 else packet
    if up_packet != packet:
        why.append(f"upsampling at packet {up_packet}")
    # An AVX2 builtin, or Intel's shuffle(); AVX2 as the compiler targets it, where that was read.
    can_permute = up_packet == 8 and (bool(builtins) or impl == "intel")
    has_avx2 = not info.target_isa or "avx2" in info.target_isa
    permute = int(can_permute and info.native_vector_width_int >= 8 and has_avx2)
    if can_permute:
        why.append(
            "AVX2 permutes on"
            if permute
            else "no AVX2 permutes: the compiler targets no AVX2"
            if info.native_vector_width_int >= 8
            else f"no AVX2 permutes: native_vector_width_int {info.native_vector_width_int or 'not reported'}"
        )
    cull_lanes = 8 if is_cpu and (impl == "pocl" or (impl == "intel" and width >= 16)) else 1
    if cull_lanes > 1:
        why.append("light lists 8 objects at a time")
    wg = max(1, info.max_work_group_size)

    def fit(shape: tuple[int, int]) -> tuple[int, int]:
        return fit_work_group(shape, wg)

    return DeviceProfile(
        name=info.device,
        platform=info.platform,
        is_cpu=is_cpu,
        is_pocl=impl == "pocl",
        is_oclgrind=impl == "oclgrind",
        packet=packet,
        int64_atomics="cl_khr_int64_extended_atomics" in info.extensions,
        max_work_group=wg,
        global_mem=info.global_mem_size,
        max_alloc=info.max_mem_alloc_size,
        impl=impl,
        builtins=builtins,
        permute=permute,
        cull_lanes=cull_lanes,
        upsample_packet=up_packet,
        vector_width=width,
        local_packet=fit((4, 4)),
        local_scalar=fit((8, 8)),
        why="; ".join(why),
    )


def _kind_name(dev: cl.Device) -> str:
    t = dev.type
    if t & cl.device_type.GPU:
        return "gpu"
    if t & cl.device_type.CPU:
        return "cpu"
    if t & cl.device_type.ACCELERATOR:
        return "accelerator"
    return "other"


# ------------------------------------------------------------------------------------- optional ICDs

INTEL_FIX = "pip install 'clsdf[intel]' (intel-opencl-rt with intel-cmplr-lib-rt)"
_icd_state: dict[str, str | None] = {}


def intel_library() -> str | None:
    """Path of Intel's OpenCL CPU runtime (``libintelocl.so``) installed from PyPI, or None.

    The ``intel-opencl-rt`` wheel puts the library in the environment's data folder and ships an ICD file
    naming a build-machine path, so the ICD loader never finds it by itself. The path comes from the
    distribution's own file list, so a venv, ``--user`` or ``--prefix`` install are found alike.
    """
    from importlib import metadata

    try:
        dist = metadata.distribution("intel-opencl-rt")
    except metadata.PackageNotFoundError:
        return None
    for f in dist.files or ():
        if f.name == "libintelocl.so":
            path = os.path.realpath(str(dist.locate_file(f)))
            return path if os.path.isfile(path) else None
    return None


def register_optional_icds() -> None:
    """Let PyOpenCL's ICD loader see Intel's runtime where it is installed; once, before the first listing.

    The loader (ocl-icd) reads ``OCL_ICD_FILENAMES`` on its first use and loads those libraries beside the
    ICD files of its vendors folder (PoCL's and Oclgrind's, from their wheels). Nothing is written to disk.
    ``CLSDF_ICD_AUTO=0`` turns this off; a path already in the variable is not added twice.
    """
    if "done" in _icd_state:
        return
    _icd_state["done"] = "1"
    if os.environ.get("CLSDF_ICD_AUTO", "1") == "0":
        return
    lib = intel_library()
    _icd_state["intel"] = lib
    if lib is None:
        return
    names = [x for x in os.environ.get("OCL_ICD_FILENAMES", "").split(":") if x]
    if lib not in names and not any(os.path.basename(x).startswith("libintelocl") for x in names):
        os.environ["OCL_ICD_FILENAMES"] = ":".join([*names, lib])


def intel_problem() -> str | None:
    """Why Intel's runtime, though installed, lists no platform: the dynamic loader's own words, or None."""
    lib = _icd_state.get("intel") or intel_library()
    if lib is None:
        return f"Intel's OpenCL runtime is not installed: {INTEL_FIX}"
    import ctypes

    try:
        ctypes.CDLL(lib)
    except OSError as exc:
        return f"Intel's OpenCL runtime at {lib} does not load ({exc}); reinstall it: {INTEL_FIX}"
    if os.environ.get("CLSDF_ICD_AUTO", "1") == "0":
        return "CLSDF_ICD_AUTO=0 keeps Intel's OpenCL runtime out of the device list; unset it"
    return f"Intel's OpenCL runtime at {lib} loads but lists no device (was PyOpenCL used before clsdf?)"


def context_problem(dev: cl.Device, exc: Exception) -> str:
    """One line for a device that lists itself but gives no context, naming the fix where it is known."""
    what = f"{dev.name.strip()} ({dev.platform.name.strip()}) gives no OpenCL context ({exc})"
    if _is_intel_cpu(dev):
        arch, where = intel_target_arch()
        if arch != "auto" and arch not in INTEL_ARCHS:  # as the runtime reads them: lower case
            return (
                f"{INTEL_ARCH_VAR}={arch!r} (from {where}): {what}: Intel's runtime takes no such CPU name;"
                f" expected auto or one of {', '.join(INTEL_ARCHS)}, or --device pocl"
            )
    return f"{what}; pick another with --device (clsdf devices lists them)"


def list_devices() -> list[tuple[int, int, cl.Platform, cl.Device]]:
    """All (platform index, device index, platform, device) tuples; empty when no ICD is installed."""
    register_optional_icds()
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
    names = {"pocl": "portable computing language", "intel": "intel(r) opencl"}
    needle = names.get(low, low)
    for _pi, _di, plat, dev in entries:
        if needle in plat.name.lower() or needle in dev.name.lower() or low in plat.vendor.lower():
            return dev
    if low == "intel":
        raise DeviceError(f"{source}: no Intel OpenCL device: {intel_problem()}")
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
    for pref in ("intel(r) opencl", "portable computing language"):
        for _pi, _di, plat, dev in entries:
            if plat.name.strip().lower() == pref and dev.type & cl.device_type.CPU:
                return dev
    for _pi, _di, plat, dev in entries:
        if dev.type & cl.device_type.CPU and not _is_simulator(plat):
            return dev
    return entries[0][3]


def _is_simulator(plat: cl.Platform) -> bool:
    return "oclgrind" in plat.name.lower()


def profile_of(dev: cl.Device, packet: int | None = None) -> DeviceProfile:
    """The profile of a live device (:func:`decide` on what it reports); ``packet`` overrides the width."""
    return decide(DeviceInfo.from_cl(dev), packet)


class Device:
    """A context and an in-order profiling queue on one device, with its profile."""

    def __init__(self, spec: str | None = None, packet: int | None = None):
        self.device = select_device(spec)
        self.info = DeviceInfo.from_cl(self.device)  # what it reports, and what its compiler targets
        self.profile = decide(self.info, packet)
        try:
            self.context = cl.Context([self.device])
        except cl.Error as exc:
            raise DeviceError(context_problem(self.device, exc)) from None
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


def devices_table(spec: str | None = None, verbose: bool = False) -> str:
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
        if verbose:
            try:
                p = profile_of(dev)
            except DeviceError as exc:
                lines.append(f"      profile: none: {exc}")
                continue
            lines.append(
                f"      profile: {p.impl}, packet {p.packet}, builtins {p.builtins}, permute {p.permute},"
                f" local {p.local(p.packet)}"
                f" ({p.why})"
            )
    if not entries:
        lines.append(_describe(entries))
    return "\n".join(lines)
