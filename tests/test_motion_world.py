"""Issue 9, item 6: continuous motion on the world field, under a per-frame update budget.

The dragon walks across the room for 200 frames while the world field is updated incrementally with a small
voxel budget, so moved regions stay stale (forced to exact evaluation) for several frames. Every frame is
compared with the same frame from a renderer whose budget is unlimited (every dirty region recomputed at once:
the "full rebuild every frame" of the issue). Each tracer stops within its hit band of the surface, so two
renders may differ by two bands along a ray; IDs may differ only at a few contact and silhouette pixels.
"""

from __future__ import annotations

import numpy as np

from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings
from tests.conftest import REPO
from tests.util import MARCH_ONLY

FRAMES = 200


def test_moving_dragon_with_budget_matches_full_rebuild(device):
    sc = Scene.load(REPO / "scenes" / "room.toml")
    dragon = next(i for i, o in enumerate(sc.objects) if o.name == "dragon")
    base = np.asarray(sc.objects[dragon].position, np.float64)
    size = {"width": 48, "height": 27}

    def renderer(budget: int) -> Renderer:
        s = Settings.build(overrides={"accel.level": "world", "world.budget": budget, **MARCH_ONLY})
        return Renderer(sc, device=device, settings=s, **size)

    limited, full = renderer(3000), renderer(1 << 30)
    id_frac, depth_frac = [], []
    for f in range(FRAMES):
        # 14 units across the hall and back, turning as it goes: every frame dirties old + new bounds.
        pos = base + np.array([14.0 * np.sin(2 * np.pi * f / FRAMES), 0.0, 0.0])
        rot = (0.0, 30.0 + 1.8 * f, 0.0)
        for r in (limited, full):
            r.set_transform(dragon, position=pos, rotation=rot)
        a = limited.render(("depth", "id"))
        b = full.render(("depth", "id"))
        assert np.all(np.isfinite(a.aovs["depth"]))
        band = float(full.settings["trace.hit_epsilon"]) * full.camera().footprint * np.abs(b.aovs["depth"])
        same = (a.aovs["id"] == b.aovs["id"]) & (b.aovs["depth"] >= 0)
        id_frac.append(float(np.mean(a.aovs["id"] != b.aovs["id"])))
        depth_frac.append(float(np.mean(np.abs(a.aovs["depth"] - b.aovs["depth"])[same] > 2 * band[same])))
    id_frac, depth_frac = np.array(id_frac), np.array(depth_frac)
    # Measured (48x27, PoCL, 2026-12-13): IDs differ at most at 0.46% of pixels (6 of 1296) in a frame, 0.095% on
    # average, and no depth ever differs by more than two hit bands.
    assert id_frac.max() <= 0.01, f"IDs differ at up to {id_frac.max():.2%} of pixels"
    assert depth_frac.max() <= 0.005, f"depth beyond two hit bands at up to {depth_frac.max():.2%} of pixels"
    assert id_frac.mean() <= 0.003, f"IDs differ at {id_frac.mean():.3%} of pixels on average"
