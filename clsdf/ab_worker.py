"""The worker of ``clsdf profile --ab``: renders frames of one checkout's build on request.

Run as ``python -c SOURCE CONFIG_JSON`` with the checkout's root first on ``sys.path`` (never imported by the
package: the point is to import *another* checkout's ``clsdf``, so it uses only what every checkout has:
``Scene.load``, ``Renderer(...).render`` and ``Frame.timings``). It answers on standard output, one JSON line
per request: ``{"ready": ..., "clsdf": path}`` once built, then ``{stage: ms}`` for each ``frame`` line read
from standard input. Anything else the build prints goes to standard error.
"""

import argparse
import json
import os
import sys


def main() -> None:
    """Serve frames until standard input closes."""
    cfg = json.loads(sys.argv[1])
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # a compiler or library writing to fd 1 must not corrupt the protocol
    root = os.path.realpath(cfg["root"])
    sys.path.insert(0, root)
    import clsdf

    where = os.path.realpath(clsdf.__file__)
    if not where.startswith(os.path.join(root, "")):
        raise SystemExit(f"clsdf imported from {where}, not from the checkout {root}")
    from clsdf.cli import _settings
    from clsdf.render import Renderer
    from clsdf.scene import Scene

    scene = Scene.load(cfg["scene"])
    ns = argparse.Namespace(set=cfg["set"], preset=cfg["preset"], accel=cfg["accel"])
    r = Renderer(
        scene, device=cfg["device"], settings=_settings(ns, scene), width=cfg["width"], height=cfg["height"]
    )
    r.render(("color",))  # first-use costs (allocation, lazy set-up) belong to no frame
    device = getattr(getattr(r.device, "profile", None), "name", "?")
    ready = {"ready": True, "clsdf": where, "device": device, "width": r.width, "height": r.height}
    proto.write(json.dumps(ready) + "\n")
    for line in sys.stdin:
        if line.strip() != "frame":
            break
        proto.write(json.dumps(r.render(("color",)).timings) + "\n")


if __name__ == "__main__":
    main()
