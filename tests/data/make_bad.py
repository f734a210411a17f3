"""Generate the bad-input corpus under ``tests/data/bad/`` (issue 8). Deterministic: run it again and the
files come out byte for byte the same (``tests/test_bad_input.py`` checks that the committed corpus is what
this script writes).

    ./run python tests/data/make_bad.py [OUT_DIR]

- ``toml/``: empty, truncated, binary-garbage and NUL-byte scene files;
- ``meshes/``: for PLY, OBJ, STL and OFF: empty, truncated and garbage files, NaN vertices, out-of-range face
  indices and zero faces (point clouds); a mesh too small for a half-precision field;
- ``scenes/``: one scene per bad mesh, naming it (so ``clsdf render`` meets it as ``clsdf bake`` does);
- ``types/``: a good scene with one value replaced by one of a wrong type (or out of its range), for every
  key of every table: ``<place>__<kind>.toml``.

``CASES`` (written to ``cases.json``) maps each file to the command that must reject it: ``render`` or
``bake``, and the substrings its one error line must hold.
"""

from __future__ import annotations

import json
import random
import shutil
import struct
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "bad"

# ---- a good scene, as plain data ---------------------------------------------------------------------------

BASE: dict = {
    "camera": {
        "position": [0.0, 1.0, 5.0],
        "target": [0.0, 0.5, 0.0],
        "up": [0.0, 1.0, 0.0],
        "fov": 40.0,
        "resolution": [16, 12],
    },
    "lights": [{"position": [2.0, 4.0, 3.0], "color": [1.0, 1.0, 1.0], "intensity": 1.0, "radius": 0.0}],
    "materials": {"m": {"color": [0.8, 0.8, 0.8], "specular": 32.0, "specular_strength": 0.25}},
    "objects": [
        {
            "name": "ball",
            "material": "m",
            "position": [0.0, 0.5, 0.0],
            "rotation": [0.0, 0.0, 0.0],
            "scale": 1.0,
            "shape": {"sphere": {"radius": 0.5}},
        },
        {
            "name": "crate",
            "material": "m",
            "position": [1.0, 0.5, 0.0],
            "shape": {"box": {"size": [1.0, 1.0, 1.0]}},
        },
        {
            "name": "tetra",
            "material": "m",
            "mesh": "../../scenes/assets/tetra.obj",
            "field": {"resolution": 16, "precision": "half"},
        },
    ],
    "sky": {"zenith": [0.3, 0.5, 0.8]},
    "settings": {"trace": {"max_steps": 64}},
}

# What each place holds, and the wrong values for that kind (TOML literals). Every one of them is invalid:
# a wrong type, a non-finite number, or a value outside the documented range.
WRONG: dict[str, dict[str, str]] = {
    "vec3": {
        "string": '"up"',
        "number": "1.0",
        "bool": "true",
        "short": "[1.0, 2.0]",
        "long": "[1.0, 2.0, 3.0, 4.0]",
        "strings": '["a", "b", "c"]',
        "nan": "[nan, 0.0, 0.0]",
        "inf": "[0.0, inf, 0.0]",
        "table": "{ x = 1.0 }",
        "date": "1979-05-27",
        "nested": "[[1.0], [2.0], [3.0]]",
    },
    "colour": {"string": '"red"', "negative": "[-1.0, 0.5, 0.5]", "nan": "[nan, 0.5, 0.5]", "short": "[0.5]"},
    "number": {
        "string": '"1"',
        "bool": "false",
        "array": "[1.0]",
        "table": "{ v = 1.0 }",
        "nan": "nan",
        "inf": "inf",
        "date": "1979-05-27T07:32:00Z",
        "huge": "1e300",
    },
    "positive": {"zero": "0.0", "negative": "-1.0", "string": '"big"', "nan": "nan", "inf": "inf"},
    "fov": {"zero": "0.0", "straight": "180.0", "negative": "-10.0", "string": '"wide"', "nan": "nan"},
    "size2": {
        "string": '"16x12"',
        "float": "[16.5, 12.0]",
        "zero": "[0, 12]",
        "huge": "[100000, 12]",
        "short": "[16]",
        "negative": "[-16, 12]",
        "bool": "[true, 12]",
    },
    "string": {"number": "1", "bool": "true", "array": '["m"]', "table": '{ name = "m" }', "empty": '""'},
    "name": {"number": "1", "bool": "true", "array": '["ball"]', "table": "{ n = 1 }"},
    "mesh": {
        "number": "1",
        "bool": "true",
        "array": '["a.obj"]',
        "missing": '"no_such_mesh.obj"',
        "directory": '"."',
        "format": '"mesh.xyz"',
    },
    "table": {"number": "1", "string": '"sphere"', "array": "[1, 2]", "bool": "true", "empty": "{}"},
    "integer": {
        "string": '"64"',
        "float": "64.5",
        "zero": "0",
        "negative": "-1",
        "bool": "true",
        "huge": "1e12",
    },
    "precision": {"unknown": '"double"', "number": "16", "bool": "true"},
}

PLACES: dict[str, tuple[tuple, str]] = {
    "camera.position": (("camera", "position"), "vec3"),
    "camera.target": (("camera", "target"), "vec3"),
    "camera.up": (("camera", "up"), "vec3"),
    "camera.fov": (("camera", "fov"), "fov"),
    "camera.resolution": (("camera", "resolution"), "size2"),
    "camera": (("camera",), "table"),
    "lights0.position": (("lights", 0, "position"), "vec3"),
    "lights0.color": (("lights", 0, "color"), "colour"),
    "lights0.intensity": (("lights", 0, "intensity"), "number"),
    "lights0.radius": (("lights", 0, "radius"), "number"),
    "materials.m.color": (("materials", "m", "color"), "colour"),
    "materials.m.specular": (("materials", "m", "specular"), "number"),
    "materials.m": (("materials", "m"), "table"),
    "objects0.material": (("objects", 0, "material"), "string"),
    "objects0.name": (("objects", 0, "name"), "name"),
    "objects0.position": (("objects", 0, "position"), "vec3"),
    "objects0.rotation": (("objects", 0, "rotation"), "vec3"),
    "objects0.scale": (("objects", 0, "scale"), "positive"),
    "objects0.shape": (("objects", 0, "shape"), "table"),
    "objects0.shape.sphere.radius": (("objects", 0, "shape", "sphere", "radius"), "positive"),
    "objects1.shape.box.size": (("objects", 1, "shape", "box", "size"), "vec3"),
    "objects2.mesh": (("objects", 2, "mesh"), "mesh"),
    "objects2.field.resolution": (("objects", 2, "field", "resolution"), "integer"),
    "objects2.field.precision": (("objects", 2, "field", "precision"), "precision"),
    "sky.zenith": (("sky", "zenith"), "colour"),
    "settings.trace.max_steps": (("settings", "trace", "max_steps"), "integer"),
}
# Not every wrong kind applies everywhere: an empty table is a wrong shape, but "{}" for [camera] is caught as
# a missing key, which the table kind covers already. A string for a numeric setting is accepted on purpose:
# [settings] values go through the same parser as --set key=value strings.
SKIP = {
    ("camera", "empty"),
    ("materials.m", "empty"),
    ("objects0.shape", "empty"),
    ("settings.trace.max_steps", "string"),
}


class Raw(str):
    """A TOML literal to emit as it is."""


def toml_value(v) -> str:
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def toml(d: dict) -> str:
    """One ``key = value`` line per top-level key (inline tables and arrays of inline tables)."""
    return "".join(f"{k} = {toml_value(v)}\n" for k, v in d.items())


def replaced(path: tuple, literal: str) -> dict:
    d = json.loads(json.dumps(BASE))
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = Raw(literal)
    return d


# ---- meshes ------------------------------------------------------------------------------------------------

TETRA_V = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]
TETRA_F = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]


def ply_ascii(v, f) -> bytes:
    head = (
        f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty float x\nproperty float y\n"
        f"property float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = "".join(f"{a} {b} {c}\n" for a, b, c in v) + "".join(f"3 {a} {b} {c}\n" for a, b, c in f)
    return (head + body).encode()


def ply_binary(v, f) -> bytes:
    head = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\n"
        f"property float y\nproperty float z\nelement face {len(f)}\n"
        "property list uchar int vertex_indices\nend_header\n"
    ).encode()
    body = b"".join(struct.pack("<3f", *p) for p in v) + b"".join(struct.pack("<B3i", 3, *t) for t in f)
    return head + body


def obj(v, f) -> bytes:
    return (
        "".join(f"v {a} {b} {c}\n" for a, b, c in v)
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
    ).encode()


def off(v, f) -> bytes:
    return (
        f"OFF\n{len(v)} {len(f)} 0\n"
        + "".join(f"{a} {b} {c}\n" for a, b, c in v)
        + "".join(f"3 {a} {b} {c}\n" for a, b, c in f)
    ).encode()


def stl_binary(v, f, count: int | None = None) -> bytes:
    n = len(f) if count is None else count
    out = b"clsdf bad corpus".ljust(80, b" ") + struct.pack("<I", n)
    for t in f:
        out += struct.pack("<3f", 0.0, 0.0, 0.0) + b"".join(struct.pack("<3f", *v[i]) for i in t) + b"\0\0"
    return out


def stl_ascii(v, f) -> bytes:
    s = "solid bad\n"
    for t in f:
        s += " facet normal 0 0 0\n  outer loop\n" + "".join(
            f"   vertex {v[i][0]} {v[i][1]} {v[i][2]}\n" for i in t
        )
        s += "  endloop\n endfacet\n"
    return (s + "endsolid bad\n").encode()


def meshes(rng: random.Random) -> dict[str, bytes]:
    nan_v = [(float("nan"), 0.0, 0.0)] + TETRA_V[1:]
    far_f = TETRA_F[:-1] + [(1, 2, 99)]
    garbage = bytes(rng.randrange(256) for _ in range(700))
    out = {}
    for ext, good in (
        ("ply", ply_binary(TETRA_V, TETRA_F)),
        ("obj", obj(TETRA_V, TETRA_F)),
        ("off", off(TETRA_V, TETRA_F)),
        ("stl", stl_binary(TETRA_V, TETRA_F)),
    ):
        out[f"empty.{ext}"] = b""
        out[f"truncated.{ext}"] = good[: len(good) * 2 // 3]
        out[f"garbage.{ext}"] = garbage
        out[f"whitespace.{ext}"] = b"\n \n\t\n"
    out["nan_vertices.ply"] = ply_ascii(nan_v, TETRA_F)
    out["nan_vertices.obj"] = obj(nan_v, TETRA_F)
    out["nan_vertices.off"] = off(nan_v, TETRA_F)
    out["nan_vertices.stl"] = stl_ascii(nan_v, TETRA_F)
    out["inf_vertices.obj"] = obj([(float("inf"), 0.0, 0.0)] + TETRA_V[1:], TETRA_F)
    out["bad_index.ply"] = ply_ascii(TETRA_V, far_f)
    out["bad_index.obj"] = obj(TETRA_V, far_f)
    out["bad_index.off"] = off(TETRA_V, far_f)
    out["negative_index.off"] = off(TETRA_V, TETRA_F[:-1] + [(1, 2, -7)])
    out["zero_faces.ply"] = ply_ascii(TETRA_V, [])
    out["zero_faces.obj"] = obj(TETRA_V, [])
    out["zero_faces.off"] = off(TETRA_V, [])
    out["zero_faces.stl"] = stl_binary(TETRA_V, [])
    out["stl_count_lies.stl"] = stl_binary(TETRA_V, TETRA_F, count=1000)
    out["degenerate.obj"] = obj([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.0, 0.0)], [(0, 1, 2)])
    out["one_point.off"] = off([(1.0, 1.0, 1.0)] * 4, TETRA_F)
    # 2e-8 across: every distance rounds to zero in half precision (the default), so the bake refuses
    out["too_small_for_half.obj"] = obj([tuple(2e-8 * x for x in p) for p in TETRA_V], TETRA_F)
    return out


# ---- scene files -------------------------------------------------------------------------------------------


def toml_files(rng: random.Random) -> dict[str, bytes]:
    good = toml(BASE).encode()
    return {
        "empty.toml": b"",
        "whitespace.toml": b"\n\n   \n",
        "truncated.toml": good[: len(good) // 2],
        "truncated_string.toml": b'[camera]\nposition = [0.0, 1.0, 5.0]\ntarget = "unterminated\n',
        "garbage.toml": bytes(rng.randrange(256) for _ in range(400)),
        "nul_bytes.toml": good[:40] + b"\0\0\0" + good[40:],
        "utf16.toml": good.decode().encode("utf-16"),
        "only_comment.toml": b"# a scene file with nothing in it\n",
        "duplicate_key.toml": b"[camera]\nfov = 40.0\nfov = 50.0\n",
        "deep_nesting.toml": b"x = " + b"[" * 400 + b"]" * 400 + b"\n",
        "huge_array.toml": b"[camera]\nposition = [" + b", ".join([b"0.0"] * 20000) + b"]\n",
    }


def cases() -> dict[str, dict]:
    """file (relative to ``bad/``) -> {"command": "render" | "bake", "needles": [...]}: what rejects it."""
    c: dict[str, dict] = {}
    for name in toml_files(random.Random(0)):
        c[f"toml/{name}"] = {"command": "render", "needles": [name]}
    for name in meshes(random.Random(0)):
        c[f"meshes/{name}"] = {"command": "bake", "needles": [name]}
        c[f"scenes/mesh_{name}.toml"] = {"command": "render", "needles": [name]}
    for place, (_path, kind) in PLACES.items():
        for wrong in WRONG[kind]:
            if (place, wrong) in SKIP:
                continue
            c[f"types/{place}__{wrong}.toml"] = {"command": "render", "needles": [f"{place}__{wrong}.toml"]}
    return c


def write(out: Path = OUT) -> int:
    """(Re)write the corpus into ``out``; returns the number of files."""
    rng = random.Random(8)
    if out.exists():
        shutil.rmtree(out)
    files: dict[str, bytes] = {}
    for name, data in toml_files(rng).items():
        files[f"toml/{name}"] = data
    for name, data in meshes(rng).items():
        files[f"meshes/{name}"] = data
        scene = json.loads(json.dumps(BASE))
        scene["objects"][2]["mesh"] = f"../meshes/{name}"
        files[f"scenes/mesh_{name}.toml"] = toml(scene).encode()
    for place, (path, kind) in PLACES.items():
        for wrong, literal in WRONG[kind].items():
            if (place, wrong) in SKIP:
                continue
            files[f"types/{place}__{wrong}.toml"] = toml(replaced(path, literal)).encode()
    files["cases.json"] = (json.dumps(cases(), indent=1, sort_keys=True) + "\n").encode()
    for rel, data in files.items():
        p = out / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return len(files)


if __name__ == "__main__":
    dest = Path(sys.argv[1]) if len(sys.argv) > 1 else OUT
    print(f"wrote {write(dest)} files under {dest}")
