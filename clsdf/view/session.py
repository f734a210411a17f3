"""One open page's view: its camera, AOV, settings and animation time, and the renderer that draws them.

State changes (:meth:`Session.handle`) run on the server's event loop and only record what the page asked for;
:meth:`Session.render` runs on the server's single render thread and brings the renderer up to date: a camera
move is ``Renderer.set_camera`` (no rebuild: the anchor mechanism), a setting, preset or scene change builds a
new renderer (programs are cached by source, so a level or setting seen before costs ~0.1 s), and a change that
the renderer refuses is reported and undone, keeping the last good renderer.
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass, field

import numpy as np

from clsdf.accel import scene_bounds
from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings

from .colorize import colorize, heat
from .protocol import ProtocolError

PICK_AOVS = ("depth", "normal", "id", "steps")
JPEG_QUALITY = 85  # 640x360 room: 1.2 ms and ~30 KB per frame with Pillow (setup.cfg's view extra)


def jpeg(rgb: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """(H, W, 3) uint8 -> JPEG bytes."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buf, "JPEG", quality=quality)
    return buf.getvalue()


def one_line(exc: BaseException) -> str:
    """An exception's text as one printable line (names from the user may hold control characters)."""
    msg = " ".join(str(exc).split())
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in msg)[:2000]


def cam_dict(c) -> dict:
    return {"position": list(c.position), "target": list(c.target), "up": list(c.up), "fov": float(c.fov)}


@dataclass
class Options:
    """What ``clsdf view``'s command line fixed for every page."""

    device: object = None
    preset: str | None = None
    overrides: dict = field(default_factory=dict)  # dotted key -> raw value, as --set and --accel gave them
    width: int | None = None
    height: int | None = None
    moving_divisor: int = 1  # render at 1/divisor of the size while the camera moves (1: never)


@dataclass
class Snapshot:
    """What one frame is to show: taken on the event loop, read by the render thread."""

    version: int
    scene: Scene
    settings: Settings
    camera: dict | None  # None: the scene's (animated) camera
    aov: str
    frame: float
    low: bool
    preset: str | None
    overrides: dict


class Session:
    """The view of one page (one WebSocket)."""

    def __init__(self, scene: Scene, options: Options, renderer: Renderer | None = None):
        self.options = options
        self.scene = scene
        self.preset = options.preset
        self.overrides = dict(options.overrides)
        self.settings = self._build_settings(scene, self.preset, self.overrides)
        self.good = (scene, self.preset, dict(self.overrides), self.settings)
        self.camera: dict | None = None  # set by the page; None follows the scene's camera
        self.stamp = 0.0  # the page's clock at its newest camera message
        self.moving = False
        self.aov = "color"
        tl = scene.timeline
        self.anim_frame = float(tl.first) if tl else 0.0
        self.playing = False
        self.version = 0  # bumped by every change that alters the image
        self.shown = -1  # the version of the newest frame sent
        self.still = 0  # frames rendered since the last change (TAA converges over taa.samples of them)
        self.seq = 0
        self.acked = 0
        self.renderers: dict[bool, Renderer] = {}  # False: full size, True: moving size
        if renderer is not None:
            self.renderers[False] = renderer
        self.built_for: dict[bool, tuple] = {False: (scene, self.settings)} if renderer else {}
        self.shown_renderer: Renderer | None = None
        self._last_play = time.perf_counter()

    # -- on the event loop ------------------------------------------------------------------------------------
    @staticmethod
    def _build_settings(scene: Scene, preset: str | None, overrides: dict) -> Settings:
        where = f"{scene.path}: [settings]" if scene.path else "scene [settings]"
        return Settings.build(
            preset=preset, scene_settings=scene.settings, overrides=overrides, scene_where=where
        )

    def hello(self) -> dict:
        from clsdf.render import AOVS
        from clsdf.settings import PRESETS

        from .protocol import spec_table

        return {
            **self.settings_message(),
            "type": "hello",
            "scene": str(self.scene.path or ""),
            "aovs": list(AOVS),
            "presets": list(PRESETS),
            "spec": spec_table(),
            "camera": self.current_camera(),
            "timeline": self.timeline(),
            "objects": [{"name": o.name, "material": o.material} for o in self.scene.objects],
        }

    def timeline(self) -> dict | None:
        tl = self.scene.timeline
        return None if tl is None else {"fps": tl.fps, "first": tl.first, "last": tl.last}

    def settings_message(self) -> dict:
        return {
            "type": "settings",
            "preset": self.preset,
            "settings": dict(self.settings),
            "changed": self.settings.diff(),
        }

    def current_camera(self) -> dict:
        if self.camera is not None:
            return dict(self.camera)
        from clsdf.animation import camera_at

        return cam_dict(camera_at(self.scene.camera, self.anim_frame))

    def _changed(self) -> None:
        self.version += 1
        self.still = 0

    def handle(self, msg: dict) -> list[dict]:
        """Apply one checked message (:func:`clsdf.view.protocol.parse`); returns the replies to send.

        Raises ProtocolError or UserError for a request that cannot be met; nothing has changed then."""
        t = msg["type"]
        if t == "camera":
            self.camera = {k: list(msg[k]) for k in ("position", "target", "up")} | {"fov": msg["fov"]}
            self.stamp, self.moving = msg["stamp"], msg["moving"]
            self._changed()
            return []
        if t == "aov":
            self.aov = msg["name"]
            self._changed()
            return []
        if t in ("set", "preset"):
            preset, overrides = self.preset, dict(self.overrides)
            if t == "set":
                overrides[msg["key"]] = msg["value"]
            else:
                preset, overrides = msg["name"], {}
            self.settings = self._build_settings(self.scene, preset, overrides)  # UserError: nothing changed
            self.preset, self.overrides = preset, overrides
            self._changed()
            return [self.settings_message()]
        if t == "reset":
            self.camera = None
            self._changed()
            return [{"type": "camera", **self.current_camera()}]
        if t == "frame":
            self.camera = self.framing()
            self._changed()
            return [{"type": "camera", **self.camera}]
        if t == "pick":  # the server runs it on the render thread (it renders the pick AOVs)
            return []
        if t == "ack":
            self.acked = max(self.acked, msg["seq"])
            return []
        if t in ("play", "scrub"):
            tl = self.scene.timeline
            if tl is None:
                raise ProtocolError(f"{t}: this scene is not animated (it has no [timeline])")
            if t == "play":
                self.playing = msg["playing"]
                self._last_play = time.perf_counter()
            else:
                if not tl.first <= msg["frame"] <= tl.last:
                    raise ProtocolError(
                        f"scrub: frame {msg['frame']:g} is outside the timeline {tl.first}..{tl.last}"
                    )
                self.anim_frame = msg["frame"]
                self._changed()
            return []
        return []  # measure: the server runs it (it takes seconds)

    def set_scene(self, scene: Scene) -> None:
        """A reloaded scene file; the page's camera stays unless the file's camera changed."""
        settings = self._build_settings(scene, self.preset, self.overrides)  # UserError: keep the old scene
        if cam_dict(scene.camera) != cam_dict(self.scene.camera):
            self.camera = None
        self.scene, self.settings = scene, settings
        tl = scene.timeline
        self.anim_frame = min(max(self.anim_frame, tl.first), tl.last) if tl else 0.0
        self._changed()

    def framing(self) -> dict:
        """A camera looking along the current view direction that holds the scene's finite bounds."""
        cam = self.current_camera()
        r = self.renderers.get(False)
        b = scene_bounds(self.scene, getattr(r, "fields", None))
        if b is None:
            return cam_dict(self.scene.camera)
        lo, hi = b
        center = 0.5 * (lo + hi)
        radius = 0.5 * float(np.linalg.norm(hi - lo))
        d = np.subtract(cam["target"], cam["position"])
        d = d / np.linalg.norm(d)
        w, h = self.size()
        half = np.radians(cam["fov"]) / 2
        half = min(half, np.arctan(np.tan(half) * w / h))
        dist = radius / np.sin(half)
        return {
            "position": list(center - d * dist),
            "target": list(center),
            "up": cam["up"],
            "fov": cam["fov"],
        }

    def size(self, low: bool = False) -> tuple[int, int]:
        w = self.scene.camera.resolution[0] if self.options.width is None else self.options.width
        h = self.scene.camera.resolution[1] if self.options.height is None else self.options.height
        d = self.options.moving_divisor if low else 1
        return max(1, w // d), max(1, h // d)

    def wants_frame(self) -> bool:
        """Whether a frame is due: something changed, TAA is still converging, or the animation plays."""
        if self.acked < self.seq:  # backpressure: the page has not shown the last frame yet
            return False
        if self.version != self.shown or self.playing:
            return True
        return bool(self.settings["taa.enabled"]) and self.still < int(self.settings["taa.samples"])

    def snapshot(self) -> Snapshot:
        if self.playing and self.scene.timeline is not None:
            tl = self.scene.timeline
            now = time.perf_counter()
            span = tl.last - tl.first + 1
            self.anim_frame = (
                tl.first + (self.anim_frame - tl.first + (now - self._last_play) * tl.fps) % span
            )
            self._last_play = now
            self._changed()
        low = self.moving and self.options.moving_divisor > 1
        return Snapshot(
            self.version,
            self.scene,
            self.settings,
            self.camera,
            self.aov,
            self.anim_frame,
            low,
            self.preset,
            dict(self.overrides),
        )

    def rendered(self, snap: Snapshot) -> None:
        self.shown = snap.version
        self.still += 1
        self.seq += 1

    def undo(self) -> None:
        """Back to the last scene and settings a renderer accepted."""
        self.scene, self.preset, overrides, self.settings = self.good
        self.overrides = dict(overrides)
        self._changed()

    # -- on the render thread ---------------------------------------------------------------------------------
    def _renderer(self, snap: Snapshot) -> Renderer:
        r = self.renderers.get(snap.low)
        built = self.built_for.get(snap.low)
        if r is None or built is None or built[0] is not snap.scene or built[1] is not snap.settings:
            w, h = self.size(snap.low)
            r = Renderer(snap.scene, device=self.options.device, settings=snap.settings, width=w, height=h)
            self.renderers[snap.low] = r
            self.built_for[snap.low] = (snap.scene, snap.settings)
            if not snap.low:
                self.renderers.pop(True, None)  # the moving one follows the full one's scene and settings
                self.built_for.pop(True, None)
            r._viewer_cam = r._viewer_frame = None
        return r

    def render(self, snap: Snapshot) -> tuple[dict, bytes]:
        """Render and encode one frame; returns its header and JPEG. UserError: the renderer refused the
        snapshot's scene or settings (the caller undoes them)."""
        from clsdf.animation import is_animated, scene_at
        from clsdf.frames import place

        t0 = time.perf_counter()
        r = self._renderer(snap)
        self.good = (snap.scene, snap.preset, snap.overrides, snap.settings)
        if is_animated(snap.scene) and r._viewer_frame != snap.frame:
            place(r, snap.scene, snap.frame)
            r._viewer_frame = snap.frame
        cam = snap.camera if snap.camera is not None else cam_dict(scene_at(snap.scene, snap.frame).camera)
        if cam != r._viewer_cam:
            r.set_camera(cam["position"], cam["target"], cam["up"], cam["fov"])
            r._viewer_cam = cam
        # The shown AOV only (and depth, which masks the sky in false colour): the pick AOVs are rendered
        # when a pixel is picked, not read back with every frame (81 ms of a 640x360 frame when they were).
        aovs = (snap.aov,) if snap.aov == "color" else tuple(dict.fromkeys((snap.aov, "depth")))
        t1 = time.perf_counter()
        f = r.render(aovs)
        t2 = time.perf_counter()
        img = colorize(snap.aov, f, snap.settings)
        t_img = time.perf_counter()
        data = jpeg(img)
        t3 = time.perf_counter()
        self.shown_renderer = r
        header = {
            "kind": "frame",
            "aov": snap.aov,
            "width": f.width,
            "height": f.height,
            "timings": {k: round(v, 3) for k, v in f.timings.items()},
            "setup_ms": round(1e3 * (t1 - t0), 3),
            "render_ms": round(1e3 * (t2 - t1), 3),
            "encode_ms": round(1e3 * (t3 - t2), 3),  # colorize_ms (false colour or sRGB) + the JPEG
            "colorize_ms": round(1e3 * (t_img - t2), 3),
            "frame": snap.frame,
            "low": snap.low,
        }
        return header, data

    def pick(self, x: float, y: float) -> dict:
        """What the view shows at (x, y) in [0, 1] of the image: the renderer of the last frame renders the
        G-buffer again there, without jitter (render thread)."""
        r = getattr(self, "shown_renderer", None)
        if r is None:
            raise ProtocolError("pick: no frame has been rendered yet")
        f = r.render(PICK_AOVS, jitter=(0.0, 0.0))
        p = {k: f.aovs[k] for k in PICK_AOVS} | {"scene": r.scene}
        h, w = p["depth"].shape
        i, j = min(int(y * h), h - 1), min(int(x * w), w - 1)
        depth = float(p["depth"][i, j])
        out = {"type": "pick", "x": x, "y": y, "pixel": [j, i], "steps": int(p["steps"][i, j])}
        if depth < 0:
            return out | {"object": None, "material": None, "depth": None, "normal": None}
        obj = p["scene"].objects[int(p["id"][i, j])]
        n = [round(float(v), 4) for v in p["normal"][i, j]]
        return out | {"object": obj.name, "material": obj.material, "depth": depth, "normal": n}

    def measure(self) -> tuple[dict, bytes]:
        """The current view's errors against the reference (clsdf/reference.py, clsdf/metrics.py) and the
        FLIP map as a JPEG heat map."""
        from clsdf import metrics
        from clsdf.measure import mesh_cell, references, srgb

        r = self.renderers.get(False)
        if r is None:
            raise ProtocolError("measure: no frame has been rendered yet")
        refs = references(r.scene, r.settings, r.width, r.height, device=r.device)
        f = r.render(("color", *PICK_AOVS), jitter=(0.0, 0.0))
        out = metrics.geometry_metrics(f.aovs, refs.geometry.aovs(), refs.footprint, mesh_cell(r))
        img = srgb(f.color)
        out["psnr"] = metrics.psnr(img, refs.image)
        out["flip"], fmap = metrics.flip(img, refs.image)
        return {k: (None if not np.isfinite(v) else float(v)) for k, v in out.items()}, jpeg(heat(fmap))

    def close(self) -> None:
        """Free the renderers (their device buffers go with them)."""
        self.renderers.clear()
        self.built_for.clear()
        self.shown_renderer = None
