"""Feature sets: what a scene and its settings need, computed once, emitted as sorted ``-D`` build options.

A program is built from its stage source plus a feature set; kernels branch with ``#if KEY``. Every key is
always emitted (``0`` when off), and ``kernels/include/features.h`` fails the build on a missing key, so a
kernel can never silently compile a feature out because the host forgot to say.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

# Keys that every program receives. Adding a field below adds a key; features.h must check it (a test does).


@dataclass(frozen=True)
class FeatureSet:
    """Build-time switches for one program. Values are small ints; names become ``-D`` keys in upper case.

    Attributes
    ----------
    pw : rays per work-item (1 on GPUs, 16 on PoCL; platform.h)
    clsdf_builtins : use clang builtins in place of out-of-line OpenCL built-ins (PoCL on x86)
    has_analytic : the scene has analytic objects (generated ``scene.h`` code)
    has_mesh : the scene has mesh objects (field atlas)
    field_half : fields stored as half (else float)
    id_bits : object ID width in the G-buffer and tile lists, 8 or 16
    normal_tetra : normals by tetrahedral differences (4 samples) instead of central (6)
    normal_forward : normals by forward differences (4 samples: the point, then +x, +y and +z from it)
    relax : over-relaxed sphere tracing with its fallback (lossy setting ``trace.relax`` > 1)
    has_sss : some material needs the SSS thickness
    has_shadow : some light casts shadows
    has_ao : ambient occlusion is on
    n_objects : number of objects (sizes loops that the compiler may unroll)
    tile_cull : trace evaluates only its 8x8 tile's object list (tile_cull stage; lossless)
    taa : temporal anti-aliasing resolves the frame (taa stage; jittered projection)
    motion_blur : motion blur from the velocity buffer (motion_blur stage)
    box_key64 : per-box keys are 64-bit (cl_khr_int64_extended_atomics), else 32-bit (trace_box stage)
    world_field : trace steps on the world field in empty space (world_update stage; lossless)
    packet_list : capacity of the effect kernels' per-packet object lists (packet_cull.h; a fuller packet
        walks every object)
    bound_skip : mesh unions skip the instances whose box bound cannot beat the running minimum (field.h;
        lossless); off at the naive and deferred levels, whose union samples every field at every step
    """

    pw: int = 1
    clsdf_builtins: int = 0
    has_analytic: int = 0
    has_mesh: int = 0
    field_half: int = 1
    id_bits: int = 8
    normal_tetra: int = 0
    normal_forward: int = 0
    relax: int = 0
    has_sss: int = 0
    has_shadow: int = 0
    has_ao: int = 0
    n_objects: int = 0
    tile_cull: int = 0
    taa: int = 0
    motion_blur: int = 0
    box_key64: int = 0
    world_field: int = 0
    packet_list: int = 64
    bound_skip: int = 1

    def __post_init__(self) -> None:
        if self.pw not in (1, 4, 8, 16):
            raise ValueError(f"FeatureSet.pw={self.pw}; expected one of 1, 4, 8, 16")
        if self.id_bits not in (8, 16):
            raise ValueError(f"FeatureSet.id_bits={self.id_bits}; expected 8 or 16")
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int) or isinstance(v, bool):
                raise TypeError(f"FeatureSet.{f.name} must be an int, got {v!r}")

    @staticmethod
    def keys() -> list[str]:
        """Every build key, upper case, sorted."""
        return sorted(f.name.upper() for f in fields(FeatureSet))

    def options(self) -> list[str]:
        """``-DKEY=value`` for every key, sorted by key: the same set always gives the same options."""
        return [f"-D{k.upper()}={v}" for k, v in sorted(asdict(self).items(), key=lambda kv: kv[0].upper())]

    def with_(self, **changes: int) -> FeatureSet:
        return replace(self, **changes)
