"""The scene model and its TOML loader.

A scene file (TOML, read with ``tomllib``) has these tables; every key is checked, and an unknown one is
reported with the nearest valid name::

    [camera]            position, target (required); up = [0, 1, 0];
                        fov = 45 (vertical degrees, 0 < fov < 180); resolution = [1280, 720] (each 1..16384)
    [[lights]]          position (required); color = [1, 1, 1] (>= 0); intensity = 1 (>= 0); radius = 0 (>= 0)
    [materials.NAME]    color (required, each in [0, 1]); specular = 32 (Blinn-Phong exponent, >= 1);
                        specular_strength = 0.25 (>= 0);
                        sss = { color (>= 0), density (> 0), distortion = 0.2, power = 4, scale = 1 }
    [[objects]]         material (required, a NAME above); name = "object<i>" (unique); position = [0, 0, 0];
                        rotation = [0, 0, 0] (degrees, X then Y then Z); scale = 1 (> 0); and exactly one of
                        shape = SHAPE (see clsdf.scene_shapes) or mesh = "path relative to this file" with
                        field = { resolution = 64 (8..1024) | cell = S (> 0), border = 3 (1..16),
                                  precision = "half" | "float", storage = "dense" | "bricks",
                                  thin = 0 (cells, 0..4: a shell around parts thinner than the field
                                  resolves, clsdf.thin; dense storage) }
    [sky]               zenith, horizon, ground: colours (>= 0)
    [timeline]          fps = 24 (> 0); frames = [first, last] (integers); camera = [ KEY, ... ]: the
                        camera's keyframes; objects have theirs in animation = [ KEY, ... ]
                        (KEY = { frame = F, position, ..., interpolation }: see clsdf.animation)
    [settings]          renderer settings, kept raw as dotted keys ("trace.max_steps");
                        clsdf.settings checks them

Errors are :class:`SceneError` (a :class:`clsdf.errors.UserError`), one line:
``"<file>:<line>: <place>: <problem>; expected <choices>"``.

Scene files are untrusted. Every string left in a loaded :class:`Scene` is a constant from this package's
tables (``Prim.kind``, ``Op.op``, parameter names, ``MeshRef.precision``), except three free-text kinds that
no one may place into kernel source, build options or shell commands: material names, object names, and raw
``settings`` values (``clsdf.settings`` validates those against its own choices). Numbers are finite and
bounded (``scene_check.MAX_ABS``), so the code generator can format them as float32 literals; positions up to
``scene_check.MAX_POSITION``, since only their float64 differences from the camera reach the kernels.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from clsdf.animation import Timeline, parse_keys, parse_timeline
from clsdf.errors import choices, nearest
from clsdf.scene_check import (
    Ctx,
    SceneError,
    array,
    describe,
    integer,
    keys,
    number,
    position,
    quote,
    string,
    table,
    vec3,
)
from clsdf.scene_locate import Path as KeyPath
from clsdf.scene_shapes import OPS, PRIMITIVES, Budget, Op, Prim, Repeat, Shape, Transform, Vec3, parse_shape

__all__ = [
    "OPS",
    "PRIMITIVES",
    "SSS",
    "Camera",
    "Light",
    "Material",
    "MeshRef",
    "Object",
    "Op",
    "Prim",
    "Repeat",
    "Scene",
    "SceneError",
    "Shape",
    "Sky",
    "Transform",
    "Vec3",
]

MAX_OBJECTS = 65535
MAX_LIGHTS = 1024
MAX_MATERIALS = 255  # material indices travel in 8 bits
MAX_SCENE_NODES = 65536  # analytic shape nodes over all objects: bounds the generated program
MAX_NAME = 256  # characters in a material or object name
MAX_FILE_BYTES = 64 << 20
MAX_SETTINGS_DEPTH = 8
MIN_UP_ANGLE_DEG = 0.5  # below this the camera basis (cross of forward and up) is numerically meaningless
MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".off", ".ply", ".stl")
PRECISIONS = ("half", "float")
STORAGES = ("dense", "bricks")  # clsdf.bricks: sparse 8-bit bricks in a narrow band
DEFAULT_FIELD_RESOLUTION = 64

_TOP = ("camera", "lights", "materials", "objects", "settings", "sky", "timeline")
_CAMERA = ("fov", "position", "resolution", "target", "up")
_LIGHT = ("color", "intensity", "position", "radius")
_MATERIAL = ("color", "specular", "specular_strength", "sss")
_SSS = ("color", "density", "distortion", "power", "scale")
_OBJECT = ("animation", "field", "material", "mesh", "name", "position", "rotation", "scale", "shape")
_FIELD = ("border", "cell", "precision", "resolution", "storage", "thin")
MAX_THIN_CELLS = 4.0  # clsdf.thin: a shell wider than this rounds the whole mesh, not its thin parts
_SKY = ("ground", "horizon", "zenith")
_SETTING_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_TOML_POS = re.compile(r"\s*\(at line (\d+), column (\d+)\)\s*$")
_TOML_END = re.compile(r"\s*\(at end of document\)\s*$")


@dataclass(frozen=True)
class Camera:
    """A pinhole camera; ``fov`` is the vertical field of view in degrees, ``resolution`` (width, height)."""

    position: Vec3
    target: Vec3
    up: Vec3
    fov: float
    resolution: tuple[int, int]
    animation: tuple = ()  # clsdf.animation.Key, in frame order


@dataclass(frozen=True)
class Light:
    """A point light; ``radius`` is its size (softens shadows), 0 for a point."""

    position: Vec3
    color: Vec3
    intensity: float
    radius: float = 0.0


@dataclass(frozen=True)
class SSS:
    """Translucency (Barré-Brisebois & Bouchard style): colour, thickness density and the lobe's shape."""

    color: Vec3
    density: float
    distortion: float = 0.2
    power: float = 4.0
    scale: float = 1.0


@dataclass(frozen=True)
class Material:
    """Blinn-Phong material. ``name`` is free text from the file and never reaches kernel code."""

    name: str
    color: Vec3
    specular: float = 32.0
    specular_strength: float = 0.25
    sss: SSS | None = None


@dataclass(frozen=True)
class MeshRef:
    """A mesh to bake into a distance field: exactly one of ``resolution`` (cells along the longest side) and
    ``cell`` (cell size in object units) is set."""

    path: Path
    resolution: int | None
    cell: float | None
    border: int = 3
    precision: str = "half"
    storage: str = "dense"
    thin: float = 0.0  # clsdf.thin's shell, in cells (0: off)

    @property
    def bake_settings(self) -> dict:
        """The keyword arguments of :func:`clsdf.fieldcache.get_field` for this mesh: one field per value."""
        return {
            "resolution": self.resolution if self.cell is None else None,
            "cell": self.cell,
            "border": self.border,
            "precision": self.precision,
            "storage": self.storage,
            "thin": self.thin,
        }


@dataclass(frozen=True)
class Object:
    """One scene object: ``shape`` (analytic) or ``mesh``, exactly one of them; ``place`` is ``"objects[i]"``
    for messages. ``name`` is free text and never reaches kernel code."""

    name: str
    material: str
    position: Vec3
    rotation: Vec3
    scale: float
    shape: Shape | None
    mesh: MeshRef | None
    place: str
    animation: tuple = ()  # clsdf.animation.Key, in frame order


@dataclass(frozen=True)
class Sky:
    """Gradient sky colours (linear RGB)."""

    zenith: Vec3 = (0.35, 0.5, 0.8)
    horizon: Vec3 = (0.75, 0.8, 0.9)
    ground: Vec3 = (0.3, 0.28, 0.25)


@dataclass(frozen=True)
class Scene:
    """A checked scene. Build it with :meth:`load` (a file) or :meth:`from_dict` (generators, tests).

    ``settings`` holds the ``[settings]`` table flattened to sorted dotted keys with raw values (arrays as
    tuples), e.g. ``(("trace.max_steps", 256),)``.
    """

    path: Path | None
    camera: Camera
    lights: tuple[Light, ...]
    materials: tuple[Material, ...]
    objects: tuple[Object, ...]
    sky: Sky = Sky()
    settings: tuple[tuple[str, object], ...] = ()
    timeline: Timeline | None = None  # [timeline]: frame rate and range (clsdf.animation)

    def material_index(self, name: str) -> int:
        """Index of material ``name`` in :attr:`materials`; ``KeyError`` if there is none."""
        for i, m in enumerate(self.materials):
            if m.name == name:
                return i
        raise KeyError(f"no material {name!r}; the scene has {choices(m.name for m in self.materials)}")

    @classmethod
    def load(cls, path: str | Path) -> Scene:
        """Read and check a TOML scene file.

        Raises
        ------
        SceneError
            A missing, unreadable, non-UTF-8 or malformed file, or any invalid content.
        """
        return cls.from_dict(*_read(path))

    @classmethod
    def loads(cls, text: str, path: str | Path | None = None) -> Scene:
        """Check a scene given as TOML text; ``path`` names it in errors and anchors relative mesh paths."""
        label = "<scene>" if path is None else str(path)
        return cls.from_dict(_parse_toml(text, label), path, text)

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], path: str | Path | None = None, text: str | None = None
    ) -> Scene:
        """Check a scene given as the dict ``tomllib`` would return.

        Parameters
        ----------
        data : dict
            The scene tables; arrays may be lists or tuples (or 1-D numpy arrays for vectors).
        path : path-like, optional
            The file it came from: names the file in errors, and relative mesh paths are taken from its
            directory (else from the working directory).
        text : str, optional
            The file's text, used only to find line numbers for errors.
        """
        label = "<scene>" if path is None else str(path)
        ctx = Ctx(label, text)
        p = None if path is None else Path(path)
        return _scene(ctx, data, p)

    def with_camera(self, **changes: Any) -> Scene:
        """A copy with camera fields replaced (``resolution=(w, h)`` for --width/--height), checked again."""
        cam = dataclasses.replace(self.camera, **changes)
        fields = {f.name: getattr(cam, f.name) for f in dataclasses.fields(cam) if f.name != "animation"}
        ctx = Ctx("<scene>" if self.path is None else str(self.path), None)
        checked = dataclasses.replace(_camera(ctx, fields, ("camera",)), animation=cam.animation)
        return dataclasses.replace(self, camera=checked)


# -- reading the file -----------------------------------------------------------------------------------
def _read(path: str | Path) -> tuple[dict[str, Any], Path, str]:
    label, p = str(path), Path(path)

    def fail(problem: str, expected: str | None = None, line: int | None = None, col: int | None = None):
        return SceneError(label, line, "", problem, expected, col)

    try:
        special = p.exists() and not p.is_dir() and not p.is_file()
    except (OSError, ValueError):
        special = False  # open() below reports it
    if special:
        # a FIFO or device would block or never end
        raise fail("not a regular file", "a TOML scene file")
    try:
        with p.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise fail("scene file not found") from None
    except IsADirectoryError:
        raise fail("is a directory, not a scene file", "a TOML scene file") from None
    except PermissionError:
        raise fail("cannot read the scene file: permission denied") from None
    except (OSError, ValueError) as e:
        raise fail(f"cannot read the scene file: {getattr(e, 'strerror', None) or e}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise fail(f"the scene file is larger than {MAX_FILE_BYTES >> 20} MiB")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        col = e.start - (raw.rfind(b"\n", 0, e.start) + 1) + 1
        raise fail(f"not valid UTF-8 (byte 0x{raw[e.start]:02x})", "a UTF-8 text file", line, col) from None
    text = text.removeprefix("\ufeff")  # tomllib rejects a byte-order mark, editors write one
    return _parse_toml(text, label), p, text


def _parse_toml(text: str, label: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = str(e)
        m = _TOML_POS.search(msg)
        if m:
            line, col = int(m.group(1)), int(m.group(2))
        else:
            lines = text.split("\n")
            line, col = len(lines), len(lines[-1]) + 1
        msg = _TOML_END.sub("", _TOML_POS.sub("", msg))
        raise SceneError(label, line, "", f"invalid TOML: {msg}", None, col) from None
    except RecursionError:
        # tomllib recurses once per nesting level of arrays and inline tables
        raise SceneError(label, None, "", "invalid TOML: arrays or tables nested too deeply") from None


# -- the tables ------------------------------------------------------------------------------------------
def _scene(ctx: Ctx, data: Any, path: Path | None) -> Scene:
    d = table(ctx, data, (), "a table of scene tables")
    keys(ctx, d, (), _TOP)
    if "camera" not in d:
        ctx.fail(("camera",), "missing table [camera]", "a [camera] table with position and target")
    camera = _camera(ctx, d["camera"], ("camera",))
    lights = tuple(
        _light(ctx, v, ("lights", i)) for i, v in enumerate(_array_of_tables(ctx, d, "lights", MAX_LIGHTS))
    )
    materials = _materials(ctx, d.get("materials", {}))
    base = Path.cwd() if path is None else path.parent
    budget = Budget(MAX_SCENE_NODES)
    objects = tuple(
        _object(ctx, v, i, materials, base, budget)
        for i, v in enumerate(_array_of_tables(ctx, d, "objects", MAX_OBJECTS))
    )
    _unique_names(ctx, objects)
    sky = _sky(ctx, d["sky"], ("sky",)) if "sky" in d else Sky()
    settings = _settings(ctx, d["settings"]) if "settings" in d else ()
    timeline = None
    if "timeline" in d:
        timeline, cam_keys = parse_timeline(ctx, d["timeline"], ("timeline",))
        camera = dataclasses.replace(camera, animation=cam_keys)
    return Scene(path, camera, lights, materials, objects, sky, settings, timeline)


def _array_of_tables(ctx: Ctx, d: dict[str, Any], key: str, limit: int) -> list[Any] | tuple[Any, ...]:
    v = d.get(key, [])
    if not isinstance(v, list | tuple):
        ctx.fail((key,), f"got {describe(v)}", f"an array of tables [[{key}]]")
    if len(v) > limit:
        ctx.fail((key,), f"{len(v)} entries is too many", f"at most {limit}")
    return v


def _camera(ctx: Ctx, v: Any, p: KeyPath) -> Camera:
    d = table(ctx, v, p)
    keys(ctx, d, p, _CAMERA, required=("position", "target"))
    pos = position(ctx, d["position"], p + ("position",))
    target = position(ctx, d["target"], p + ("target",))
    up = vec3(ctx, d.get("up", (0.0, 1.0, 0.0)), p + ("up",))
    fov = number(ctx, d.get("fov", 45.0), p + ("fov",), lo=0.0, hi=180.0, lo_open=True, hi_open=True)
    r = array(ctx, d.get("resolution", (1280, 720)), p + ("resolution",), 2, "[width, height]")
    w, h = (integer(ctx, c, p + ("resolution", i), 1, 16384) for i, c in enumerate(r))
    fwd = tuple(t - q for t, q in zip(target, pos, strict=True))
    f_len = math.sqrt(sum(c * c for c in fwd))
    # Relative to the position: float64 resolves 2e-16 of it, and the view direction is formed in float64.
    if f_len < 1e-12 * max(1.0, *(abs(c) for c in pos)):
        ctx.fail(
            p + ("target",), "target equals position: the camera looks nowhere", "a target away from position"
        )
    u_len = math.sqrt(sum(c * c for c in up))
    if u_len < 1e-12:
        ctx.fail(p + ("up",), "up is the zero vector", "a non-zero vector, e.g. [0, 1, 0]")
    cross = (
        fwd[1] * up[2] - fwd[2] * up[1],
        fwd[2] * up[0] - fwd[0] * up[2],
        fwd[0] * up[1] - fwd[1] * up[0],
    )
    sin = math.sqrt(sum(c * c for c in cross)) / (f_len * u_len)
    if sin < math.sin(math.radians(MIN_UP_ANGLE_DEG)):
        ctx.fail(
            p + ("up",),
            f"up is parallel to the view direction target - position "
            f"(angle {math.degrees(math.asin(min(sin, 1.0))):.2g} degrees)",
            f"an up vector at least {MIN_UP_ANGLE_DEG:g} degrees away from the view direction",
        )
    return Camera(pos, target, up, fov, (w, h))


def _light(ctx: Ctx, v: Any, p: KeyPath) -> Light:
    d = table(ctx, v, p)
    keys(ctx, d, p, _LIGHT, required=("position",))
    return Light(
        position(ctx, d["position"], p + ("position",)),
        vec3(ctx, d.get("color", (1.0, 1.0, 1.0)), p + ("color",), lo=0.0),
        number(ctx, d.get("intensity", 1.0), p + ("intensity",), lo=0.0),
        number(ctx, d.get("radius", 0.0), p + ("radius",), lo=0.0),
    )


def _materials(ctx: Ctx, v: Any) -> tuple[Material, ...]:
    d = table(ctx, v, ("materials",), "a table of [materials.NAME] tables")
    if len(d) > MAX_MATERIALS:
        ctx.fail(("materials",), f"{len(d)} materials is too many", f"at most {MAX_MATERIALS}")
    out = []
    for name, m in d.items():
        p: KeyPath = ("materials", name)
        if not name or len(name) > MAX_NAME:
            ctx.fail(p, "material name is empty or too long", f"1 to {MAX_NAME} characters")
        t = table(ctx, m, p, "a table with color, specular, specular_strength, sss")
        keys(ctx, t, p, _MATERIAL, required=("color",))
        sss = _sss(ctx, t["sss"], p + ("sss",)) if "sss" in t else None
        out.append(
            Material(
                name,
                vec3(ctx, t["color"], p + ("color",), lo=0.0, hi=1.0),
                number(ctx, t.get("specular", 32.0), p + ("specular",), lo=1.0),
                number(ctx, t.get("specular_strength", 0.25), p + ("specular_strength",), lo=0.0),
                sss,
            )
        )
    return tuple(out)


def _sss(ctx: Ctx, v: Any, p: KeyPath) -> SSS:
    d = table(ctx, v, p, "a table { color = [r, g, b], density = D }")
    keys(ctx, d, p, _SSS, required=("color", "density"))
    return SSS(
        vec3(ctx, d["color"], p + ("color",), lo=0.0),
        number(ctx, d["density"], p + ("density",), lo=0.0, lo_open=True),
        number(ctx, d.get("distortion", 0.2), p + ("distortion",), lo=0.0),
        number(ctx, d.get("power", 4.0), p + ("power",), lo=0.0, lo_open=True),
        number(ctx, d.get("scale", 1.0), p + ("scale",), lo=0.0),
    )


def _object(ctx: Ctx, v: Any, i: int, materials: tuple[Material, ...], base: Path, budget: Budget) -> Object:
    p: KeyPath = ("objects", i)
    d = table(ctx, v, p)
    keys(ctx, d, p, _OBJECT, required=("material",))
    name = f"object{i}"
    if "name" in d:
        name = string(ctx, d["name"], p + ("name",))
        if not name or len(name) > MAX_NAME:
            ctx.fail(p + ("name",), "object name is empty or too long", f"1 to {MAX_NAME} characters")
    mat = string(ctx, d["material"], p + ("material",))
    names = [m.name for m in materials]
    if mat not in names:
        if not names:
            ctx.fail(
                p + ("material",), f"unknown material {quote(mat)}", "a [materials.NAME] table (none defined)"
            )
        ctx.fail(
            p + ("material",),
            f"unknown material {quote(mat)}{nearest(mat, names)}",
            f"one of: {choices(names)}",
        )
    mat = names[names.index(mat)]
    if ("shape" in d) == ("mesh" in d):
        where = p + ("mesh",) if "mesh" in d else p
        ctx.fail(where, "give exactly one of 'shape' and 'mesh'", 'shape = { ... } or mesh = "file"')
    if "field" in d and "mesh" not in d:
        ctx.fail(p + ("field",), "'field' applies only to mesh objects", 'mesh = "file" with it, or no field')
    shape = mesh = None
    if "shape" in d:
        budget.object_nodes = 0
        shape = parse_shape(ctx, d["shape"], p + ("shape",), budget)
    else:
        mesh = _mesh(ctx, d, p, base)
    return Object(
        name,
        mat,
        position(ctx, d.get("position", (0.0, 0.0, 0.0)), p + ("position",)),
        vec3(ctx, d.get("rotation", (0.0, 0.0, 0.0)), p + ("rotation",)),
        number(ctx, d.get("scale", 1.0), p + ("scale",), lo=0.0, lo_open=True),
        shape,
        mesh,
        f"objects[{i}]",
        parse_keys(ctx, d["animation"], p + ("animation",), camera=False) if "animation" in d else (),
    )


def _mesh(ctx: Ctx, d: dict[str, Any], p: KeyPath, base: Path) -> MeshRef:
    mp = p + ("mesh",)
    rel = string(ctx, d["mesh"], mp, what="a path to a mesh file, relative to the scene file")
    try:
        full = (base / rel).resolve()
        ok_file = full.is_file()
        exists = ok_file or full.exists()
    except (OSError, ValueError, RuntimeError):
        ctx.fail(mp, f"mesh path {quote(rel)} cannot be used", "a path to a mesh file")
    if not exists:
        ctx.fail(
            mp, f"mesh file not found: {quote(rel)} (looked for {quote(str(full), 200)})", "an existing file"
        )
    if not ok_file:
        ctx.fail(mp, f"mesh path {quote(rel)} is not a regular file", "a mesh file")
    if full.suffix.lower() not in MESH_SUFFIXES:
        ctx.fail(
            mp, f"unsupported mesh format {quote(full.suffix or rel)}", f"one of: {', '.join(MESH_SUFFIXES)}"
        )
    fp = p + ("field",)
    f = table(ctx, d.get("field", {}), fp, "a table { resolution = N } or { cell = S }")
    keys(ctx, f, fp, _FIELD)
    if "resolution" in f and "cell" in f:
        ctx.fail(fp + ("cell",), "give either 'resolution' or 'cell', not both", "one of them")
    res = cell = None
    if "cell" in f:
        cell = number(ctx, f["cell"], fp + ("cell",), lo=0.0, lo_open=True)
    else:
        res = integer(ctx, f.get("resolution", DEFAULT_FIELD_RESOLUTION), fp + ("resolution",), 8, 1024)
    border = integer(ctx, f.get("border", 3), fp + ("border",), 1, 16)
    precision = string(ctx, f.get("precision", "half"), fp + ("precision",), PRECISIONS)
    storage = string(ctx, f.get("storage", "dense"), fp + ("storage",), STORAGES)
    thin = number(ctx, f.get("thin", 0.0), fp + ("thin",), lo=0.0, hi=MAX_THIN_CELLS)
    if thin > 0 and storage != "dense":
        ctx.fail(
            fp + ("thin",), "a shell around thin parts is baked into dense fields only", 'storage = "dense"'
        )
    return MeshRef(full, res, cell, border, precision, storage, thin)


def _unique_names(ctx: Ctx, objects: tuple[Object, ...]) -> None:
    first: dict[str, int] = {}
    for i, o in enumerate(objects):
        j = first.setdefault(o.name, i)
        if j != i:
            ctx.fail(
                ("objects", i, "name"),
                f"duplicate object name {quote(o.name)} (also objects[{j}])",
                "unique names",
            )


def _sky(ctx: Ctx, v: Any, p: KeyPath) -> Sky:
    d = table(ctx, v, p)
    keys(ctx, d, p, _SKY)
    dflt = Sky()
    return Sky(
        *(vec3(ctx, d.get(k, getattr(dflt, k)), p + (k,), lo=0.0) for k in ("zenith", "horizon", "ground"))
    )


def _settings(ctx: Ctx, v: Any) -> tuple[tuple[str, object], ...]:
    out: dict[str, object] = {}

    def flat(t: Any, p: KeyPath) -> None:
        if len(p) > MAX_SETTINGS_DEPTH:
            ctx.fail(p, "settings nested too deep", f"at most {MAX_SETTINGS_DEPTH} levels")
        for k, x in table(ctx, t, p, "a table of settings").items():
            if not _SETTING_KEY.match(k):
                ctx.fail(p + (k,), f"setting name {quote(k)} is not an identifier", "letters, digits and _")
            if isinstance(x, dict):
                flat(x, p + (k,))
            else:
                out[".".join(str(s) for s in p[1:] + (k,))] = _raw(ctx, x, p + (k,), 0)

    flat(v, ("settings",))
    return tuple(sorted(out.items()))


def _raw(ctx: Ctx, x: Any, p: KeyPath, depth: int) -> object:
    """A setting's value, kept raw but hashable (arrays as tuples) and finite."""
    if isinstance(x, bool | str | int):
        return x
    if isinstance(x, float):
        if not math.isfinite(x):
            ctx.fail(p, f"{x} is not a finite number", "a finite number")
        return x
    if isinstance(x, list | tuple) and depth < MAX_SETTINGS_DEPTH:
        return tuple(_raw(ctx, c, p + (i,), depth + 1) for i, c in enumerate(x))
    ctx.fail(p, f"got {describe(x)}", "a boolean, number, string or array of them")
