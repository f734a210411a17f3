"""Device choice: spec forms, environment order, Oclgrind never by default, profiles, the table, no prompt."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pyopencl as cl
import pytest

from clsdf.image import read_image
from hostsched import device as hd
from hostsched.device import DeviceError, DeviceInfo, devices_table, list_devices, profile_of, select_device
from tests.conftest import REPO

ENTRIES = list_devices()


def _find(pred):
    for pi, di, plat, dev in ENTRIES:
        if pred(plat, dev):
            return pi, di, dev
    return None


POCL = _find(lambda p, d: "portable computing language" in p.name.lower())
OCLGRIND = _find(lambda p, d: "oclgrind" in p.name.lower())
needs_pocl = pytest.mark.skipif(POCL is None, reason="PoCL is not installed (pip install 'clsdf[pocl]')")
needs_oclgrind = pytest.mark.skipif(OCLGRIND is None, reason="Oclgrind is not installed")


@pytest.fixture
def clean_env(monkeypatch):
    for k in ("CLSDF_DEVICE", "PYOPENCL_CTX", "CLSDF_PACKET"):
        monkeypatch.delenv(k, raising=False)
    return monkeypatch


def _same(a: cl.Device, b: cl.Device) -> bool:
    return a.int_ptr == b.int_ptr


def test_index_specs(clean_env):
    assert ENTRIES, "no OpenCL device at all"
    for pi, di, _plat, dev in ENTRIES:
        assert _same(select_device(f"{pi}:{di}"), dev)
    for pi in {e[0] for e in ENTRIES}:
        first = next(e[3] for e in ENTRIES if e[0] == pi)
        assert _same(select_device(str(pi)), first)  # a bare platform index: its first device
        assert _same(select_device(f"{pi}:"), first)


@needs_pocl
def test_name_and_kind_specs(clean_env):
    assert _same(select_device("pocl"), POCL[2])
    assert _same(select_device("POCL"), POCL[2])  # case-insensitive
    cpu = select_device("cpu")
    assert cpu.type & cl.device_type.CPU


@needs_oclgrind
def test_oclgrind_by_name(clean_env):
    assert _same(select_device("oclgrind"), OCLGRIND[2])
    assert _same(select_device(f"{OCLGRIND[0]}:{OCLGRIND[1]}"), OCLGRIND[2])


@pytest.mark.parametrize("spec", ["nosuchdevice", "9:9", "42", "accelerator-x"])
def test_nonsense_lists_available(clean_env, spec):
    with pytest.raises(DeviceError) as exc:
        select_device(spec)
    msg = str(exc.value)
    assert msg.startswith("--device:") and spec in msg and "available:" in msg
    for pi, di, _plat, dev in ENTRIES:
        assert f"{pi}:{di} {dev.name.strip()}" in msg
    assert "\n" not in msg
    assert isinstance(exc.value, ValueError)  # the CLI's user-error contract


def test_blank_spec_is_an_error(clean_env):
    # An empty --device is "not given"; an explicit spec of blanks is a mistake.
    with pytest.raises(DeviceError, match="empty device spec"):
        hd._match("   ", ENTRIES, "--device")


@needs_pocl
@needs_oclgrind
def test_environment_order(clean_env):
    pocl, ocl = f"{POCL[0]}:{POCL[1]}", f"{OCLGRIND[0]}:{OCLGRIND[1]}"
    clean_env.setenv("PYOPENCL_CTX", ocl)
    assert _same(select_device(), OCLGRIND[2])  # PYOPENCL_CTX beats the automatic choice
    clean_env.setenv("CLSDF_DEVICE", "pocl")
    assert _same(select_device(), POCL[2])  # CLSDF_DEVICE beats PYOPENCL_CTX
    assert _same(select_device("oclgrind"), OCLGRIND[2])  # --device beats CLSDF_DEVICE
    clean_env.setenv("CLSDF_DEVICE", "nosuchdevice")
    with pytest.raises(DeviceError, match=r"^CLSDF_DEVICE: device 'nosuchdevice' matches nothing"):
        select_device()
    assert _same(select_device(pocl), POCL[2])  # an explicit spec never reads the broken variable
    clean_env.delenv("CLSDF_DEVICE")
    clean_env.setenv("PYOPENCL_CTX", "7:7")
    with pytest.raises(DeviceError, match=r"^PYOPENCL_CTX: device '7:7' does not exist"):
        select_device()


def test_automatic_choice_never_oclgrind(clean_env):
    dev = select_device()
    assert "oclgrind" not in dev.platform.name.lower()
    if POCL is not None and not any(
        d.type & cl.device_type.GPU and "oclgrind" not in p.name.lower() for _, _, p, d in ENTRIES
    ):
        intel = _find(lambda p, d: p.name.strip() == "Intel(R) OpenCL")
        # no real GPU: Intel's CPU runtime where installed, else the embedded PoCL
        assert _same(dev, intel[2] if intel else POCL[2])


def _fake(plat: str, name: str, kind: int, vendor: str = "") -> tuple:
    p = SimpleNamespace(name=plat, vendor=vendor or plat)
    return p, SimpleNamespace(name=name, type=kind, platform=p)


def test_automatic_order_on_fake_platforms(clean_env):
    """Oclgrind calls itself a GPU and may come first: a real GPU wins, then PoCL, then any CPU."""
    gpu, cpu = cl.device_type.GPU, cl.device_type.CPU
    og = _fake("Oclgrind", "Oclgrind Simulator", gpu)
    intel_cpu = _fake("Intel(R) OpenCL", "Xeon", cpu)
    pocl = _fake("Portable Computing Language", "pthread-cpu", cpu)
    nv = _fake("NVIDIA CUDA", "H100", gpu, "NVIDIA Corporation")

    def pick(*plats):
        entries = [(i, 0, p, d) for i, (p, d) in enumerate(plats)]
        clean_env.setattr(hd, "list_devices", lambda: entries)
        return select_device().name

    assert pick(og, intel_cpu, pocl, nv) == "H100"
    assert pick(og, pocl, intel_cpu) == "Xeon"  # Intel's CPU runtime, where installed, before PoCL
    assert pick(og, pocl) == "pthread-cpu"
    assert pick(og, intel_cpu) == "Xeon"
    other_cpu = _fake("Other CL", "cpu0", cpu)
    assert pick(og, other_cpu, pocl) == "pthread-cpu"  # PoCL before an unknown CPU implementation
    assert pick(og, other_cpu) == "cpu0"
    assert pick(og) == "Oclgrind Simulator"  # the only device: better than none
    clean_env.setattr(hd, "list_devices", lambda: [])
    with pytest.raises(DeviceError, match="no OpenCL devices found.*pocl"):
        select_device()
    clean_env.setattr(hd, "list_devices", lambda: [(0, 0, *og), (1, 0, *nv)])
    assert select_device("nvidia").name == "H100"  # matched by vendor too


@needs_pocl
def test_profile_packets(clean_env):
    p = profile_of(POCL[2])
    native = POCL[2].native_vector_width_float
    assert p.is_pocl and p.is_cpu and not p.is_oclgrind and p.impl == "pocl"
    # The device's vector width, capped by what its compiler targets (test_compiler_isa_caps_the_width).
    width = p.vector_width
    assert width <= native and width == min(native, hd.isa_float_width(hd.target_isa(POCL[2])) or native)
    assert p.packet == (16 if width >= 16 else 8 if width >= 8 else 4)
    assert p == hd.decide(DeviceInfo.from_cl(POCL[2]))  # the live profile is the pure decision
    assert profile_of(POCL[2], 1).packet == 1
    clean_env.setenv("CLSDF_PACKET", "8")
    assert profile_of(POCL[2]).packet == 8
    assert profile_of(POCL[2], 4).packet == 4  # an explicit packet beats the variable
    clean_env.setenv("CLSDF_PACKET", "3")
    with pytest.raises(DeviceError, match="CLSDF_PACKET"):
        profile_of(POCL[2])
    clean_env.setenv("CLSDF_PACKET", "x")
    with pytest.raises(DeviceError, match="CLSDF_PACKET: 'x'"):
        profile_of(POCL[2])
    with pytest.raises(DeviceError):
        profile_of(POCL[2], 2)
    assert p.max_work_group >= 1 and p.global_mem > 0 and p.max_alloc > 0


DEVICE_FILES = sorted((REPO / "tests" / "data" / "devices").glob("*.json"))


def _recorded(file_stem: str, platform_word: str) -> DeviceInfo:
    data = json.loads((REPO / "tests" / "data" / "devices" / f"{file_stem}.json").read_text())
    (d,) = [d for d in data["devices"] if platform_word in d["platform"]]
    return DeviceInfo.from_dict(d)


# (recording, platform, expected packet, builtins, implementation): the decisions for CPUs unlike this one.
RECORDED = [
    ("avx2-epyc", "Portable", 8, 1, "pocl"),  # AVX2: one ymm of floats, sqrt builtin for 8 lanes
    ("avx2-epyc", "Intel", 8, 0, "intel"),  # Intel vectorizes itself; no PoCL workarounds
    ("avx2-epyc", "Oclgrind", 1, 0, "oclgrind"),
    ("avx512-xeon-derived", "Portable", 16, 1, "pocl"),
    ("avx512-xeon-derived", "Intel", 16, 0, "intel"),
    # Zen 4: 16 floats reported, but PoCL's LLVM 14 compiles for znver3 (AVX2); Intel's runtime uses AVX-512.
    ("avx512-zen4-pocl-llvm14", "Portable", 8, 1, "pocl"),
    ("avx512-zen4-pocl-llvm14", "Intel", 16, 0, "intel"),
]


@pytest.mark.parametrize("stem, plat, packet, builtins, impl", RECORDED)
def test_decide_from_recorded_descriptions(clean_env, stem, plat, packet, builtins, impl):
    info = _recorded(stem, plat)
    p = hd.decide(info)
    assert (p.packet, p.builtins, p.impl) == (packet, builtins, impl), p.why
    assert p.local(p.packet) == ((4, 4) if packet > 1 else (8, 8))
    assert p.why  # says what decided it
    # An explicit width beats the device; the builtins follow the width, never the host running the test.
    width = min(info.native_vector_width_float, hd.isa_float_width(info.target_isa) or 16)
    if impl == "pocl" and width < min(
        16, info.native_vector_width_float
    ):  # refused: test_compiler_isa_caps_the_width
        with pytest.raises(DeviceError):
            hd.decide(info, 16)
    else:
        p16 = hd.decide(info, 16)
        assert p16.packet == 16 and p16.builtins == int(impl == "pocl" and width >= 16)
    assert hd.decide(info, 1).builtins == 0


def test_compiler_isa_caps_the_width(clean_env):
    """PoCL reports the CPU's width (cpuid) but compiles for its LLVM's CPU name: on the recorded Zen 4 EPYC,
    16 floats reported and znver3 (AVX2) compiled for, so packets of 8 with the AVX builtins and permutes, and
    a forced packet 16 without the AVX-512 builtin that would not build. The same decision on less ISA."""
    zen4 = _recorded("avx512-zen4-pocl-llvm14", "Portable")
    assert zen4.native_vector_width_float == 16 and zen4.target_isa == ("sse2", "avx", "avx2")
    p = hd.decide(zen4)
    assert (p.packet, p.builtins, p.permute, p.vector_width) == (8, 1, 1, 8), p.why
    assert "native_vector_width_float 16, but the compiler targets znver3 (AVX2)" in p.why
    # A packet wider than the compiler's registers: PoCL's cpuid-chosen library aborts in LLVM, so one line.
    with pytest.raises(
        DeviceError, match=r"^trace.packet 16: .* compiles for znver3 \(AVX2, 8 floats\).*1, 4, 8 or"
    ):
        hd.decide(zen4, 16)
    clean_env.setenv("CLSDF_PACKET", "16")
    with pytest.raises(DeviceError, match="^CLSDF_PACKET 16: "):
        hd.decide(zen4)
    clean_env.delenv("CLSDF_PACKET")
    assert hd.decide(_recorded("avx2-epyc", "Portable"), 16).packet == 16  # 8 reported, 8 compiled: it spills
    assert (
        hd.decide(_recorded("avx512-zen4-pocl-llvm14", "Intel"), 16).packet == 16
    )  # Intel's compiler is its own
    assert hd.decide(replace(zen4, target_isa=(*zen4.target_isa, "avx512f"))).packet == 16  # a newer LLVM
    avx = hd.decide(replace(zen4, target_isa=("sse2", "avx")))
    assert (avx.packet, avx.builtins, avx.permute) == (8, 1, 0) and "targets no AVX2" in avx.why
    sse = hd.decide(replace(zen4, target_isa=("sse2",)))
    assert (sse.packet, sse.builtins) == (4, 0)
    with pytest.raises(DeviceError, match="expected one of 1, 4 or none"):
        hd.decide(replace(zen4, target_isa=("sse2",)), 8)
    # Not read (older recordings, other implementations): the reported width alone, as before.
    assert hd.decide(replace(zen4, target_isa=())).packet == 16
    assert hd.decide(_recorded("avx512-zen4-pocl-llvm14", "Intel")).why.count("compiler targets") == 0


@needs_pocl
def test_target_isa_is_read_from_the_compiler_silently(capfd):
    """The live probe: PoCL on x86 names at least SSE2, never more than the width it reports, and prints
    nothing (its build is quiet like every other); other implementations are not probed."""
    dev = POCL[2]
    hd._isa_cache.clear()
    isa = hd.target_isa(dev)
    assert capfd.readouterr() == ("", "")
    if "x86_64" in dev.version:
        assert "sse2" in isa and hd.isa_float_width(isa) >= 4
        assert list(isa) == [n for n, _m in hd._ISA_MACROS if n in isa]  # in the ISA's own order
    for _pi, _di, plat, d in list_devices():
        if "portable computing language" not in plat.name.lower():
            assert hd.target_isa(d) == ()


def test_light_list_lanes_by_implementation(clean_env):
    """light_cull's eight-object loops (DeviceProfile.cull_lanes) on PoCL's CPU devices, and on Intel's where it
    vectorizes 16 work-items (AVX-512); at 8 (AVX2) Intel's runtime vectorizes the one-object loop across
    work-items faster, GPUs run work-items as lanes, Oclgrind checks the one-object form."""
    for stem in ("avx2-epyc", "avx512-xeon-derived", "avx512-zen4-pocl-llvm14"):
        assert hd.decide(_recorded(stem, "Portable")).cull_lanes == 8
        assert hd.decide(_recorded(stem, "Portable"), 1).cull_lanes == 8  # the object loop, not the packet
    assert hd.decide(_recorded("avx2-epyc", "Intel")).cull_lanes == 1
    for stem in ("avx512-xeon-derived", "avx512-zen4-pocl-llvm14"):
        intel = _recorded(stem, "Intel")
        assert intel.native_vector_width_float == 16
        assert hd.decide(intel).cull_lanes == 8 and hd.decide(intel, 8).cull_lanes == 8  # its width, not ours
    assert hd.decide(_recorded("avx2-epyc", "Oclgrind")).cull_lanes == 1
    gpu = replace(_recorded("avx2-epyc", "Portable"), kind="gpu")
    assert hd.decide(gpu).cull_lanes == 1
    assert "light lists 8 objects at a time" in hd.decide(_recorded("avx2-epyc", "Portable")).why


def test_permutes_follow_the_integer_width(clean_env):
    """The upsampling's AVX2 permutes (DeviceProfile.permute): PoCL (with its builtins) and Intel on the
    recorded AVX2 EPYC at p8; never at p16 or p1, on PoCL without the builtins (its shuffle() is a call), on
    Oclgrind, on an AVX-only CPU (4 ints) or where the width is not recorded; an AVX-512 CPU has them when
    p8 is asked for."""
    avx2 = _recorded("avx2-epyc", "Portable")
    assert avx2.native_vector_width_int == 8
    p = hd.decide(avx2)
    assert p.permute == 1 and "AVX2 permutes on" in p.why
    intel = _recorded("avx2-epyc", "Intel")
    assert hd.decide(intel).permute == 1 and hd.decide(replace(intel, native_vector_width_int=4)).permute == 0
    assert hd.decide(_recorded("avx2-epyc", "Oclgrind"), 8).permute == 0
    assert (
        hd.decide(replace(avx2, version="OpenCL 3.0 PoCL HSTR: pthread-aarch64-linux-gnu-a64fx")).permute == 0
    )
    assert hd.decide(avx2, 16).permute == 0 and hd.decide(avx2, 1).permute == 0
    avx = replace(avx2, native_vector_width_int=4)
    assert (hd.decide(avx).builtins, hd.decide(avx).permute) == (1, 0)
    assert "native_vector_width_int 4" in hd.decide(avx).why
    assert hd.decide(replace(avx2, native_vector_width_int=0)).permute == 0
    avx512 = _recorded("avx512-xeon-derived", "Portable")
    assert hd.decide(avx512).permute == 0 and hd.decide(avx512, 8).permute == 1
    assert hd.decide(avx512).upsample_packet == 16  # PoCL at 16: not measured, so its packet
    # Intel at 16 floats runs the upsampling at 8, with its permutes; at 8 and on PoCL, at the packet.
    for stem in ("avx512-xeon-derived", "avx512-zen4-pocl-llvm14"):
        p = hd.decide(_recorded(stem, "Intel"))
        assert (p.packet, p.upsample_packet, p.permute) == (16, 8, 1) and "upsampling at packet 8" in p.why
    assert hd.decide(intel).upsample_packet == 8 and hd.decide(intel, 16).upsample_packet == 8
    assert hd.decide(replace(intel, native_vector_width_int=4), 16).upsample_packet == 16
    assert hd.decide(intel, 1).upsample_packet == 1


def test_recorded_files_cover_avx2_and_round_trip():
    assert DEVICE_FILES, "tests/data/devices is empty"
    for f in DEVICE_FILES:
        for d in json.loads(f.read_text())["devices"]:
            info = DeviceInfo.from_dict(d)
            assert DeviceInfo.from_dict(info.as_dict()) == info
    avx2 = _recorded("avx2-epyc", "Portable")
    assert "znver3" in avx2.version and avx2.native_vector_width_float == 8


def test_decide_gpu_and_tiny_work_groups(clean_env):
    gpu = DeviceInfo(
        platform="NVIDIA CUDA",
        platform_version="OpenCL 3.0 CUDA",
        device="H100",
        version="OpenCL 3.0 CUDA",
        kind="gpu",
        vendor="NVIDIA Corporation",
        max_work_group_size=1024,
        native_vector_width_float=1,
        extensions=("cl_khr_int64_base_atomics", "cl_khr_int64_extended_atomics"),
    )
    p = hd.decide(gpu)
    assert (p.packet, p.builtins, p.impl, p.int64_atomics) == (1, 0, "nvidia", True)
    small = hd.decide(replace(gpu, max_work_group_size=32))
    assert small.local_scalar[0] * small.local_scalar[1] <= 32 and small.local_packet == (4, 4)
    # A CPU that reports 4 floats (SSE, NEON): packets of 4, no x86 builtins at that width.
    sse = replace(_recorded("avx2-epyc", "Portable"), native_vector_width_float=4)
    assert (hd.decide(sse).packet, hd.decide(sse).builtins) == (4, 0)
    arm = replace(
        _recorded("avx2-epyc", "Portable"), version="OpenCL 3.0 PoCL HSTR: pthread-aarch64-linux-gnu-a64fx"
    )
    assert hd.decide(arm).builtins == 0  # the builtins are x86's


def test_intel_runtime_found_without_an_icd_file():
    """With intel-opencl-rt installed, `clsdf devices` lists it; with discovery off, --device intel is one line."""
    lib = hd.intel_library()
    if lib is None:
        pytest.skip("Intel's OpenCL runtime is not installed (pip install 'clsdf[intel]')")
    env = {k: v for k, v in os.environ.items() if k not in ("OCL_ICD_FILENAMES", "OCL_ICD_VENDORS")}

    def devices_intel(**extra):
        cmd = [sys.executable, "-m", "clsdf.cli", "devices", "--device", "intel"]
        return subprocess.run(
            cmd, cwd=REPO, env={**env, **extra}, capture_output=True, text=True, timeout=120
        )

    r = devices_intel()
    assert r.returncode == 0 and r.stderr == "", r.stderr
    (mark,) = _marked(r.stdout)
    assert "Intel(R) OpenCL" in mark
    r = devices_intel(CLSDF_ICD_AUTO="0")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "no Intel OpenCL device" in r.stderr and "CLSDF_ICD_AUTO" in r.stderr


def test_intel_target_arch_sets_the_width(clean_env):
    """Intel's runtime told ``CL_CONFIG_CPU_TARGET_ARCH=core-avx2`` on the recorded Zen 4 EPYC still reports 16
    floats a register (its cpuid) and emits AVX2 code: the profile takes the code's width, as on a CPU with
    AVX2 alone (the recorded AVX2 EPYC's Intel profile), and says why. A forced packet 16 stays allowed: Intel's
    compiler splits it into two registers without PoCL's abort. Less ISA, less width; auto changes nothing."""
    zen4 = _recorded("avx512-zen4-pocl-llvm14", "Intel")
    avx2 = replace(zen4, target_isa=hd.INTEL_ARCHS["core-avx2"], target_cpu="core-avx2")
    p = hd.decide(avx2)
    assert (p.packet, p.vector_width, p.cull_lanes, p.upsample_packet, p.permute) == (8, 8, 1, 8, 1), p.why
    assert "native_vector_width_float 16, but the compiler targets core-avx2 (AVX2): 8 floats" in p.why
    real = hd.decide(_recorded("avx2-epyc", "Intel"))
    assert (real.packet, real.cull_lanes, real.upsample_packet, real.permute) == (8, 1, 8, 1)
    p16 = hd.decide(avx2, 16)
    assert (p16.packet, p16.cull_lanes, p16.upsample_packet, p16.builtins) == (16, 1, 8, 0)
    sse = hd.decide(replace(zen4, target_isa=hd.INTEL_ARCHS["corei7"], target_cpu="corei7"))
    assert (sse.packet, sse.permute, sse.cull_lanes) == (4, 0, 1)
    avx = hd.decide(replace(zen4, target_isa=hd.INTEL_ARCHS["corei7-avx"], target_cpu="corei7-avx"))
    assert (avx.packet, avx.permute) == (8, 0) and "targets no AVX2" in avx.why
    skx = hd.decide(replace(zen4, target_isa=hd.INTEL_ARCHS["skx"], target_cpu="skx"))
    assert skx == hd.decide(replace(zen4, target_cpu="skx"))  # AVX-512 named on an AVX-512 CPU: no change
    # Told a CPU wider than this one: its code would not run here (a signal, not an error), so one line.
    avx2_cpu = _recorded("avx2-epyc", "Intel")
    with pytest.raises(DeviceError, match=r"^CL_CONFIG_CPU_TARGET_ARCH=skx: .* reports 8: .*auto or one of"):
        hd.decide(replace(avx2_cpu, target_isa=hd.INTEL_ARCHS["skx"], target_cpu="skx"))
    assert (
        hd.decide(replace(avx2_cpu, target_isa=hd.INTEL_ARCHS["core-avx2"], target_cpu="core-avx2")) == real
    )
    # Recorded and read back: target_cpu travels in the JSON form.
    assert DeviceInfo.from_dict(avx2.as_dict()) == avx2
    assert DeviceInfo.from_dict({k: v for k, v in zen4.as_dict().items() if k != "target_cpu"}) == zen4


def test_intel_target_arch_is_read_as_the_runtime_reads_it(clean_env, tmp_path):
    """The environment first, then the cl.cfg beside libintelocl.so (the wheel's says ``auto``), else auto; an
    Intel CPU device maps the name to its ISA, other devices are not asked."""
    lib = tmp_path / "libintelocl.so"
    clean_env.delenv(hd.INTEL_ARCH_VAR, raising=False)
    assert hd.intel_target_arch(str(lib)) == ("auto", "")  # no cl.cfg
    cfg = tmp_path / "cl.cfg"
    cfg.write_text("# CL_CONFIG_CPU_TARGET_ARCH [cpu target arch] -\nCL_CONFIG_USE_VECTORIZER = True\n")
    assert hd.intel_target_arch(str(lib)) == ("auto", "")  # a comment is not a setting
    cfg.write_text("CL_CONFIG_CPU_TARGET_ARCH = core-avx2\n")
    assert hd.intel_target_arch(str(lib)) == ("core-avx2", str(cfg))
    clean_env.setenv(hd.INTEL_ARCH_VAR, " corei7-avx ")
    assert hd.intel_target_arch(str(lib)) == ("corei7-avx", "the environment")
    cpu = cl.device_type.CPU
    plat, dev = _fake("Intel(R) OpenCL", "Xeon", cpu)
    assert hd.target_isa(dev) == ("sse2", "avx") and hd.target_cpu(dev) == "corei7-avx"
    clean_env.setenv(hd.INTEL_ARCH_VAR, "auto")
    assert hd.target_isa(dev) == () and hd.target_cpu(dev) == ""
    clean_env.setenv(hd.INTEL_ARCH_VAR, "haswell")  # refused by the runtime: the context says so
    assert hd.target_isa(dev) == ()
    msg = hd.context_problem(dev, RuntimeError("Context failed: DEVICE_NOT_AVAILABLE"))
    assert msg.startswith("CL_CONFIG_CPU_TARGET_ARCH='haswell' (from the environment)") and "\n" not in msg
    assert "core-avx2" in msg and "auto" in msg and "--device pocl" in msg
    _p, gpu = _fake("NVIDIA CUDA", "H100", cl.device_type.GPU)
    assert "pick another with --device" in hd.context_problem(gpu, RuntimeError("x"))


def test_intel_with_another_target_arch_live(tmp_path):
    """Intel's runtime told core-avx2 lists 16 floats and takes packet 8 (``clsdf devices --json``), renders the
    room as on its own CPU's code within float rounding, and a name it refuses is one line and exit 2."""
    if hd.intel_library() is None:
        pytest.skip("Intel's OpenCL runtime is not installed (pip install 'clsdf[intel]')")
    env = {
        k: v for k, v in os.environ.items() if k not in ("OCL_ICD_FILENAMES", "CLSDF_DEVICE", "CLSDF_PACKET")
    }

    def clsdf(*args, arch=None):
        e = dict(env)
        e.pop(hd.INTEL_ARCH_VAR, None)
        if arch is not None:
            e[hd.INTEL_ARCH_VAR] = arch
        cmd = [sys.executable, "-m", "clsdf.cli", *args]
        return subprocess.run(cmd, cwd=REPO, env=e, capture_output=True, text=True, timeout=300)

    r = clsdf("devices", "--json", arch="core-avx2")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    (intel,) = [d for d in json.loads(r.stdout)["devices"] if d["platform"] == "Intel(R) OpenCL"]
    assert intel["target_isa"] == ["sse2", "avx", "avx2"] and intel["target_cpu"] == "core-avx2"
    assert intel["profile"]["packet"] == 8, intel["profile"]
    # The same image from AVX2 code at packet 8 as from the CPU's own (AVX-512 on the Zen 4 EPYC: packet 16,
    # bit for bit there in colour, depth, normal and ID at 320x180); float rounding is what this allows.
    imgs = []
    for arch in ("core-avx2", None):
        out = tmp_path / f"room_{arch}.exr"
        args = (
            "render",
            "scenes/room.toml",
            "--device",
            "intel",
            "--width",
            "48",
            "--height",
            "27",
            "-o",
            str(out),
        )
        r = clsdf(*args, "--aov", "depth", "--aov", "id", arch=arch)
        assert r.returncode == 0 and r.stderr == "", r.stderr
        imgs.append(read_image(out)[0])
    assert imgs[0].shape == imgs[1].shape
    assert float(np.abs(imgs[0] - imgs[1]).max()) <= 1e-4 * max(1.0, float(np.abs(imgs[1]).max()))
    r = clsdf(
        "render", "scenes/room.toml", "--device", "intel", "--width", "32", "--height", "18", arch="haswell"
    )
    assert r.returncode == 2 and r.stdout == "" and r.stderr.count("\n") == 1, r.stderr
    assert "CL_CONFIG_CPU_TARGET_ARCH='haswell'" in r.stderr and "core-avx2" in r.stderr


def test_intel_problem_names_the_fix(monkeypatch, tmp_path):
    monkeypatch.setattr(hd, "intel_library", lambda: None)
    monkeypatch.setitem(hd._icd_state, "intel", None)
    assert "pip install 'clsdf[intel]'" in hd.intel_problem()
    broken = tmp_path / "libintelocl.so"
    broken.write_bytes(b"not a library")
    monkeypatch.setitem(hd._icd_state, "intel", str(broken))
    msg = hd.intel_problem()
    assert "does not load" in msg and str(broken) in msg and "clsdf[intel]" in msg and "\n" not in msg


@needs_oclgrind
def test_profile_oclgrind_is_scalar(clean_env):
    p = profile_of(OCLGRIND[2])
    assert p.is_oclgrind and not p.is_pocl and p.packet == 1


def _marked(table: str) -> list[str]:
    return [ln for ln in table.splitlines() if ln.startswith("*")]


def test_devices_table_marks_selected(clean_env):
    table = devices_table()
    lines = table.splitlines()
    assert len(lines) == len(ENTRIES)
    chosen = select_device()
    (mark,) = _marked(table)
    pi, di = next((pi, di) for pi, di, _p, d in ENTRIES if _same(d, chosen))
    assert mark.startswith(f"* {pi}:{di} ") and chosen.name.strip() in mark
    for pi, di, plat, dev in ENTRIES:
        assert any(f"{pi}:{di}" in ln and dev.name.strip() in ln and plat.name.strip() in ln for ln in lines)
    if OCLGRIND is not None:
        (mark,) = _marked(devices_table("oclgrind"))
        assert "Oclgrind" in mark
    # A spec that matches nothing marks nothing (the CLI's render reports the error instead).
    assert _marked(devices_table("nosuchdevice")) == []


def test_never_prompts_with_stdin_closed():
    """PyOpenCL's create_some_context would ask on stdin; with it closed a prompt would fail or hang."""
    env = {k: v for k, v in os.environ.items() if k not in ("CLSDF_DEVICE", "PYOPENCL_CTX", "CLSDF_PACKET")}
    code = "from hostsched.device import Device; d = Device(); print('ok', d.profile.name)"
    r = subprocess.run(
        f'exec "{sys.executable}" -c "{code}" 0<&-',
        shell=True,
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ok ")
