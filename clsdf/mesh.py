"""Loading triangle meshes for baking, with clear errors for bad input and a watertightness diagnosis.

``load_mesh(path)`` reads any triangle format trimesh reads (see ``FORMATS``) without merging or repairing
anything (problems must stay visible to :func:`diagnose`), and raises :class:`clsdf.errors.UserError` with one
line naming the file, what is wrong and what would be valid.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from clsdf.errors import UserError

# triangle formats trimesh loads without optional dependencies
FORMATS = ("glb", "gltf", "obj", "off", "ply", "stl")


def check_mesh(vertices: np.ndarray, faces: np.ndarray, source: str) -> None:
    """Raise :class:`UserError` unless ``vertices`` (n, 3) and ``faces`` (m, 3) form a bakeable mesh."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise UserError(f"{source}: the mesh has no vertices; expected a triangle mesh")
    if f.ndim != 2 or len(f) == 0:
        raise UserError(
            f"{source}: the mesh has {len(v)} vertices but no faces (a point cloud?); "
            "expected a triangle mesh"
        )
    if f.shape[1] != 3:
        raise UserError(f"{source}: faces have {f.shape[1]} corners; expected triangles")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise UserError(
            f"{source}: {int(bad.sum())} vertices are NaN or infinite (first: vertex {i}); "
            "expected finite coordinates"
        )
    if f.min() < 0 or f.max() >= len(v):
        raise UserError(
            f"{source}: face indices out of range [{int(f.min())}, {int(f.max())}] for "
            f"{len(v)} vertices; expected 0..{len(v) - 1}"
        )
    used = v[f.reshape(-1)]
    ext = used.max(axis=0) - used.min(axis=0)
    if not (ext.max() > 0):
        raise UserError(f"{source}: the mesh has zero extent (every vertex at one point); expected a solid")
    tri = v[f].astype(np.float64)
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not (area2 > 1e-12 * float(ext.max()) ** 2).any():
        raise UserError(f"{source}: all {len(f)} triangles are degenerate (zero area); expected a surface")


def _check_binary_stl_size(p: Path) -> None:
    """A binary STL (not starting with ``solid``) is 84 + 50 n bytes for the n triangles its header counts;
    trimesh would fall back to its text parser on a mismatch and fail with an unrelated message."""
    with open(p, "rb") as fh:
        head = fh.read(84)
    if head[:5].lower() == b"solid" or len(head) < 84:
        return
    n = int.from_bytes(head[80:84], "little")
    size = p.stat().st_size
    if size != 84 + 50 * n:
        raise UserError(
            f"{p}: truncated or corrupt binary STL: its header counts {n} triangles ({84 + 50 * n} bytes), "
            f"the file has {size}; expected a whole STL file"
        )


def load_mesh(path: str | os.PathLike) -> trimesh.Trimesh:
    """Load a triangle mesh from ``path``, unprocessed (no vertex merging, no repairs).

    Raises
    ------
    UserError : missing or empty file, unsupported format, point cloud, no faces, NaN/Inf vertices,
        out-of-range indices, all-degenerate triangles, zero extent.
    """
    p = Path(path)
    ext = p.suffix.lower().lstrip(".")
    if ext not in FORMATS:
        raise UserError(f"{p}: unsupported mesh format '.{ext}'; expected one of: {', '.join(FORMATS)}")
    if not p.is_file():
        raise UserError(f"{p}: no such file; expected a mesh file ({', '.join(FORMATS)})")
    if p.stat().st_size == 0:
        raise UserError(f"{p}: the file is empty; expected a mesh ({', '.join(FORMATS)})")
    if ext == "stl":
        _check_binary_stl_size(p)
    try:
        # no force='mesh': trimesh then deep-copies textures, which needs Pillow (not a dependency); we
        # concatenate a scene's geometry ourselves and keep only vertices and faces
        loaded = trimesh.load(p, file_type=ext, process=False, skip_materials=True)
    except UserError:
        raise
    except Exception as exc:  # trimesh raises many types on malformed files
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if isinstance(exc, ImportError):  # a fallback parser's optional module: say what is wrong instead
            msg = "neither a valid binary nor a valid text file of this format"
        raise UserError(f"{p}: cannot read it as .{ext} ({msg}); expected a valid mesh file") from None
    if isinstance(loaded, trimesh.Scene):
        parts = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        if not parts:
            kinds = sorted({type(g).__name__ for g in loaded.geometry.values()}) or ["nothing"]
            raise UserError(f"{p}: the file holds {', '.join(kinds)}, no triangles; expected a triangle mesh")
        offs = np.cumsum([0] + [len(g.vertices) for g in parts[:-1]])
        vertices = np.concatenate([np.asarray(g.vertices) for g in parts])
        faces = np.concatenate([np.asarray(g.faces) + o for g, o in zip(parts, offs, strict=True)])
    elif isinstance(loaded, trimesh.Trimesh):
        vertices, faces = np.asarray(loaded.vertices), np.asarray(loaded.faces)
    else:
        n = len(getattr(loaded, "vertices", []))
        raise UserError(
            f"{p}: the file holds a {type(loaded).__name__} with {n} points and no faces; "
            "expected a triangle mesh"
        )
    faces = np.asarray(faces).reshape(-1, 3) if np.asarray(faces).size else np.zeros((0, 3), np.int64)
    check_mesh(vertices, faces, str(p))
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)


@dataclass(frozen=True)
class MeshDiagnosis:
    """Watertightness facts about a mesh (vertices merged by exact position before counting).

    Attributes
    ----------
    triangles : face count
    boundary_edges : edges used by one face (holes, open seams)
    nonmanifold_edges : edges used by three or more faces
    flipped_faces : faces whose winding disagrees with a neighbour across a manifold edge, counted per
        shell as the smaller side of the orientation split
    shells : connected components (by shared edges)
    degenerate_faces : zero-area faces
    """

    triangles: int
    boundary_edges: int
    nonmanifold_edges: int
    flipped_faces: int
    shells: int
    degenerate_faces: int

    @property
    def watertight(self) -> bool:
        return self.boundary_edges == 0 and self.nonmanifold_edges == 0 and self.flipped_faces == 0

    def warning(self, source: str = "mesh") -> str:
        """One line for the user; empty when the mesh is watertight and consistently wound."""
        if self.watertight:
            return ""
        return (
            f"{source}: not watertight ({self.boundary_edges} boundary edges, {self.nonmanifold_edges} "
            f"non-manifold edges, {self.flipped_faces} flipped faces, {self.shells} shells); signs come "
            "from the generalized winding number, so check the field where it has holes"
        )


def diagnose(mesh) -> MeshDiagnosis:
    """Count boundary, non-manifold and inconsistently wound edges and faces, and shells, of ``mesh``."""
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    _, inv = np.unique(v, axis=0, return_inverse=True)
    f = inv.reshape(-1)[f]
    tri = v[np.asarray(mesh.faces)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    degenerate = int((np.linalg.norm(cross, axis=1) == 0).sum())
    m = len(f)
    directed = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)
    face_of = np.repeat(np.arange(m), 3)
    und = np.sort(directed, axis=1)
    keep = und[:, 0] != und[:, 1]  # edges collapsed by a degenerate face are not edges
    und, directed, face_of = und[keep], directed[keep], face_of[keep]
    key = und[:, 0] * (int(inv.max()) + 1) + und[:, 1]
    uk, ui, counts = np.unique(key, return_inverse=True, return_counts=True)
    boundary = int((counts == 1).sum())
    nonmanifold = int((counts >= 3).sum())
    # manifold edges: two faces; consistent iff they traverse the edge in opposite directions
    two = counts[ui] == 2
    idx = np.flatnonzero(two)
    order = idx[np.argsort(ui[idx], kind="stable")]
    a, b = order[0::2], order[1::2]
    same_dir = directed[a, 0] == directed[b, 0]
    fa, fb = face_of[a], face_of[b]
    # shells and orientation by breadth-first search over the face adjacency
    adj: list[list[tuple[int, bool]]] = [[] for _ in range(m)]
    for x, y, s in zip(fa.tolist(), fb.tolist(), same_dir.tolist(), strict=True):
        adj[x].append((y, s))
        adj[y].append((x, s))
    # faces joined only by non-manifold edges still share a shell
    nm = np.flatnonzero(counts[ui] >= 3)
    nm = nm[np.argsort(ui[nm], kind="stable")]
    groups = np.split(face_of[nm], np.flatnonzero(np.diff(ui[nm])) + 1) if len(nm) else []
    links: list[list[int]] = [[] for _ in range(m)]
    for g in groups:
        for x in g[1:].tolist():
            links[int(g[0])].append(x)
            links[x].append(int(g[0]))
    orient = np.full(m, -1, np.int8)
    shell = np.full(m, -1, np.int64)
    flipped = 0
    n_shells = 0
    for s0 in range(m):
        if shell[s0] >= 0:
            continue
        shell[s0] = n_shells
        orient[s0] = 0
        stack, members = [s0], [s0]
        while stack:
            x = stack.pop()
            for y, same in adj[x]:
                if shell[y] < 0:
                    shell[y] = n_shells
                    orient[y] = orient[x] ^ int(same)
                    stack.append(y)
                    members.append(y)
            for y in links[x]:
                if shell[y] < 0:
                    shell[y] = n_shells
                    orient[y] = 0
                    stack.append(y)
                    members.append(y)
        ones = int(orient[members].sum())
        flipped += min(ones, len(members) - ones)
        n_shells += 1
    return MeshDiagnosis(m, boundary, nonmanifold, flipped, n_shells, degenerate)
