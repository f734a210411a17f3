"""Mesh instances: a field of the atlas plus a transform (kernels/include/mesh_objects.h ``Instance``).

Transforms are composed in float64 on the host and handed to kernels as ``local_from_world`` in
anchor-relative world space (scene space: kernels/include/scene_eval.h), so precision does not depend on the
distance from the world origin and a camera move does not change them.
"""

from __future__ import annotations

import numpy as np

#: numpy twin of ``Instance`` in mesh_objects.h (64 bytes)
INSTANCE_DTYPE = np.dtype(
    {
        "names": ["r0", "r1", "r2", "scale", "field", "id", "whole"],
        "formats": [("<f4", 4), ("<f4", 4), ("<f4", 4), "<f4", "<i4", "<i4", "<i4"],
        "offsets": [0, 16, 32, 48, 52, 56, 60],
        "itemsize": 64,
    }
)


def instance_record(
    rotation: np.ndarray,
    translation: np.ndarray,
    scale: float,
    field: int,
    obj_id: int,
    origin: np.ndarray,
    whole: bool = False,
) -> np.ndarray:
    """One ``Instance`` for ``world = R (scale * local) + translation``, relative to ``origin`` (the camera).

    rotation : (3, 3) float64 ``world_from_local`` rotation
    whole : the field's parts all cross zero (clsdf.bake.Field.whole): hits in trace.mesh_epsilon's band
    """
    r = np.asarray(rotation, np.float64)
    t = np.asarray(translation, np.float64) - np.asarray(origin, np.float64)
    m = r.T / float(scale)  # local_from_world
    w = -(m @ t)
    rec = np.zeros((), INSTANCE_DTYPE)
    rec["r0"] = [*m[0], w[0]]
    rec["r1"] = [*m[1], w[1]]
    rec["r2"] = [*m[2], w[2]]
    rec["scale"] = scale
    rec["field"] = field
    rec["id"] = obj_id
    rec["whole"] = 1 if whole else 0
    return rec


def instance_table(records: list[np.ndarray]) -> np.ndarray:
    """(n,) INSTANCE_DTYPE; at least one (zeroed) record so the device buffer is never empty."""
    out = np.zeros(max(1, len(records)), INSTANCE_DTYPE)
    for i, r in enumerate(records):
        out[i] = r
    return out
