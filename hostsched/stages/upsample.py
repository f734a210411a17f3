"""The ``upsample`` stage: low-resolution shadow/AO factors to full resolution (kernels/upsample.cl).

Methods: ``nearest``, ``bilinear``, ``gaussian`` and ``bilateral`` (the default: Gaussian weights times the
sample's distance from the pixel's tangent plane and the normals' agreement, both in scene terms).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.program import CACHE, build
from hostsched.stages.common import KernelStage, f4, size_args, tile_of, view_args

METHODS = ("nearest", "bilinear", "gaussian", "bilateral")


def _low_size(cam: CameraFrame, divisor: int) -> tuple[int, int]:
    """The low-resolution size of a factor set at ``divisor``: (ceil(W / divisor), ceil(H / divisor))."""
    return (cam.width + divisor - 1) // divisor, (cam.height + divisor - 1) // divisor


def samples_options(soa: int) -> list[str]:
    """The build options of the samples' layout (kernels/include/up_samples.h): 1 one plane per component, 0 a
    float4 per sample; both upsampling programs take them."""
    return [f"-DSAMPLES_SOA={int(soa)}"]


@dataclass(frozen=True)
class UpsampleParams:
    """method: one of METHODS; depth_sigma: tangent-plane distance scale (scene units); normal_power: exponent
    of the normal agreement; sigma: spatial Gaussian in low-resolution pixels; skip_lit (bilateral): write 255
    without the weights where every tap a packet or pixel can read is 255 (kernels/include/up_samples.h
    up_all_lit: the same bytes; False weighs every pixel, the other side of the tests and benchmarks)."""

    method: str = "bilateral"
    depth_sigma: float = 0.1
    normal_power: int = 8
    sigma: float = 0.75
    skip_lit: bool = True


class Upsample(KernelStage):
    name = "upsample"

    def __init__(self, context: cl.Context, features: FeatureSet, soa: int | None = None):
        """``soa``: the samples' layout and the packets' windows (1, PW 8 only) or not (0); None, the device
        profile's ``permute``. Tests set it to run the windows where the profile does not choose them
        (Oclgrind, whose check of the windows' reads is worth having on any machine)."""
        # One pixel per work-item for every method; on packet devices the bilateral one, the default and the
        # only one with real arithmetic, has its packet form (upsample_bilateral.cl): PoCL does not vectorize
        # the scalar kernel across work-items (its per-pixel loops); the packet form took family(20) at 640x360
        # from 12.8 to 8.5 ms of upsampling (shadow and AO; the per-lane gathers of the taps are what is left).
        # The per-pixel kernels, one per method (kernels/upsample.cl): in one kernel with the others, bilinear
        # took Intel's CPU compiler 6.6 times as long (13.2 against 2.0 ms, the room's shadow and AO at
        # 640x360). The nearest and Gaussian one is upsample_factors: upsample() is an OpenCL built-in.
        # The samples' layout (kernels/include/up_samples.h): one plane per component where the packet kernel
        # reads 4x4 windows of them and picks taps from them with AVX2 permutes (the device profile's
        # ``permute``: PoCL and Intel with AVX2 at PW 8; the room's upsampling 0.69x and 0.78x,
        # perf/README.md); a float4 per sample elsewhere.
        from hostsched.device import profile_of

        if soa is None:
            # The profile's packet for this stage (8 where its permutes need it) and whether it permutes.
            prof = profile_of(context.devices[0], features.pw)
            if features.pw > 1 and prof.upsample_packet not in (0, features.pw):
                features = replace(features, pw=prof.upsample_packet)
            soa = prof.permute  # only ever at PW 8
        elif soa and features.pw != 8:
            raise ValueError(f"the samples' windows need packet 8, not {features.pw}")
        self.soa = int(bool(soa))
        layout = samples_options(self.soa)
        super().__init__(
            context,
            features,
            kernels=("upsample_factors", "upsample_bilinear", "upsample_bilateral_px", "upsample_samples"),
            pw=1,
            options=layout,
        )
        self.pixel_kernels = {
            "bilinear": self.kernels["upsample_bilinear"],
            "bilateral": self.kernels["upsample_bilateral_px"],
        }
        self.samples_kernel = self.kernels["upsample_samples"]
        self.packet_kernel = None
        self.packet_pw = features.pw  # the packet form's width (the profile's upsample_packet)
        if features.pw > 1:
            prog = build(context, "upsample_bilateral", features.options() + layout)
            self.packet_kernel = CACHE.kernel(prog, "upsample_bilateral")
            self.packet_tile = tile_of(features.pw)
            self.packet_local = (4, 4)
        # Bilateral only: each low-resolution sample's point and normal (2 x float4), per low-resolution size,
        # owned here (a scratch the two upsample passes of a frame reuse in queue order).
        self._samples: dict[tuple[int, int], tuple[cl.Buffer, cl.Buffer]] = {}
        self._wtabs: dict[tuple[int, float], cl.Buffer] = {}
        self._dummy = cl.Buffer(context, cl.mem_flags.READ_WRITE, 16)

    def _weights(self, divisor: int, sigma: float) -> cl.Buffer:
        """The bilateral spatial weights by pixel residue (upsample.cl): (2 * divisor,) float32, cached."""
        key = (divisor, float(sigma))
        if key not in self._wtabs:
            m = np.arange(divisor, dtype=np.float64)
            u = (m - divisor // 2) / divisor
            f = u - np.floor(u)
            k = 1.0 / (2.0 * sigma * sigma)
            tab = np.concatenate([np.exp(-f * f * k), np.exp(-((1.0 - f) ** 2) * k)]).astype(np.float32)
            mf = cl.mem_flags
            self._wtabs[key] = cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tab)
        return self._wtabs[key]

    def scratch_bytes(self) -> int:
        """Bytes of the bilateral sample buffers allocated so far."""
        return sum(a.size + b.size for a, b in self._samples.values())

    def joins_divisors(self, p: UpsampleParams) -> bool:
        """Whether one launch upsamples two divisors' sets (``enqueue``'s ``other``): the bilateral packet form
        does; elsewhere ``enqueue`` launches the other set on its own."""
        return p.method == "bilateral" and self.packet_kernel is not None

    def _sample_points(
        self, prof, queue, cam: CameraFrame, p: UpsampleParams, divisor: int, gb: dict, name, wait_for
    ):
        """The bilateral weights of ``divisor`` and its low-resolution samples' points and normals: (wtab,
        spos, snrm, the samples' launch)."""
        lw, lh = _low_size(cam, divisor)
        wtab = self._weights(divisor, p.sigma)
        if (lw, lh) not in self._samples:
            mf = cl.mem_flags.READ_WRITE
            self._samples[(lw, lh)] = (
                cl.Buffer(self.context, mf, 16 * lw * lh),
                cl.Buffer(self.context, mf, 16 * lw * lh),
            )
        spos, snrm = self._samples[(lw, lh)]
        shape = (*size_args(cam.width, cam.height), np.int32(lw), np.int32(lh), np.int32(divisor))
        args = (*shape, *view_args(cam), gb["depth"], gb["normal"], spos, snrm)
        ev = self.launch(
            prof, queue, args, lw, lh, kernel=self.samples_kernel, name=f"{name} samples", wait_for=wait_for
        )
        return wtab, spos, snrm, ev

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        cam: CameraFrame,
        p: UpsampleParams,
        divisor: int,
        planes: int,
        gb: dict,
        lo: cl.Buffer,
        out: cl.Buffer,
        name: str = "upsample",
        wait_for=None,
        second: tuple[cl.Buffer, int, cl.Buffer] | None = None,
        other: tuple[int, cl.Buffer, int, cl.Buffer] | None = None,
    ) -> list[cl.Event]:
        """``lo``: (planes, ceil(H/divisor), ceil(W/divisor)) uchar; ``out``: (planes, H, W) uchar.

        ``second``: (lo2, planes2, out2), another factor set at the same divisor, upsampled in the same launch
        with the same weights (each plane as it would be alone): the shadow planes and AO share one pass.
        ``other``: (divisor, lo, planes, out), a set at another divisor: in the same launch where
        :meth:`joins_divisors` (each pixel's depth, normal and point read once for both), else in a launch of
        its own; the same bytes either way. Returns the launches' events."""
        if p.method not in METHODS:
            raise ValueError(f"upsample method {p.method!r}; expected one of {', '.join(METHODS)}")
        if other is not None and not self.joins_divisors(p):
            first = self.enqueue(prof, queue, cam, p, divisor, planes, gb, lo, out, name, wait_for, second)
            od, olo, oplanes, oout = other
            return first + self.enqueue(prof, queue, cam, p, od, oplanes, gb, olo, oout, name, wait_for)
        lw, lh = _low_size(cam, divisor)
        view = view_args(cam)
        shape = (*size_args(cam.width, cam.height), np.int32(lw), np.int32(lh), np.int32(divisor))
        spos = snrm = wtab = self._dummy
        given = list(wait_for or [])
        if p.method == "bilateral":
            wtab, spos, snrm, ev = self._sample_points(prof, queue, cam, p, divisor, gb, name, given)
            wait_for = [ev]
        up_p = f4([p.depth_sigma, p.normal_power, p.sigma, 1.0 if p.skip_lit else 0.0])
        lo2, planes2, out2 = second if second is not None else (self._dummy, 0, self._dummy)
        data = (
            gb["depth"],
            gb["normal"],
            lo,
            np.int32(planes),
            spos,
            snrm,
            wtab,
            out,
            lo2,
            np.int32(planes2),
            out2,
        )
        if p.method == "bilateral" and self.packet_kernel is not None:
            d = self._dummy
            set_b = (np.int32(1), np.int32(1), np.int32(1), d, np.int32(0), d, d, d, d)
            if other is not None:
                od, olo, oplanes, oout = other
                wtb, spb, snb, evb = self._sample_points(prof, queue, cam, p, od, gb, f"{name} 1/{od}", given)
                lwb, lhb = _low_size(cam, od)
                wait_for = [*wait_for, evb]
                set_b = (
                    np.int32(lwb),
                    np.int32(lhb),
                    np.int32(od),
                    olo,
                    np.int32(oplanes),
                    spb,
                    snb,
                    wtb,
                    oout,
                )
            return [
                self.launch(
                    prof,
                    queue,
                    (*shape, up_p, *view, *data, *set_b),
                    cam.width,
                    cam.height,
                    kernel=self.packet_kernel,
                    tile=self.packet_tile,
                    local=self.packet_local,
                    name=name,
                    wait_for=wait_for,
                )
            ]
        args = (*shape, np.int32(METHODS.index(p.method)), up_p, *view, *data)
        kernel = self.pixel_kernels.get(p.method, self.kernel)
        return [
            self.launch(prof, queue, args, cam.width, cam.height, kernel=kernel, name=name, wait_for=wait_for)
        ]
