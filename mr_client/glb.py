"""GLB (binary glTF 2.0) of the headset mesh: read with trimesh, described from its JSON chunk alone. The writer
is the mesh stage's (`limrsf.mesh.glb.encode_glb`: Y-up, linear COLOR_0, the paper's look), re-exported here.

glTF is Y-up, right-handed, metres; our map frame is Z-up: (x, y, z) -> (x, z, -y), and back (x, y, z) -> (x, -z, y).
COLOR_0 is linear RGB by the glTF spec; PLY colours are sRGB, so colours are converted back on the way in.
"""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np

from limrsf.errors import InputError
from limrsf.mesh.glb import LINEAR_TO_SRGB, R_GLTF_MAP, encode_glb

__all__ = ["GLB_MAGIC", "describe_glb", "encode_glb", "glb_json", "read_glb"]

GLB_MAGIC = 0x46546C67  # "glTF"
JSON_CHUNK = 0x4E4F534A  # "JSON"


def _vertex_colors(mesh) -> np.ndarray | None:
    visual = mesh.visual
    if visual.kind == "vertex":
        return np.asarray(visual.vertex_colors, np.uint8)
    color = getattr(visual, "vertex_attributes", {}).get("color")  # COLOR_0 next to a material
    return None if color is None or len(color) != len(mesh.vertices) else np.asarray(color, np.uint8)


def read_glb(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(positions (N, 3) float32 in our Z-up frame, triangles (F, 3) uint32, rgba (N, 4) uint8 sRGB or None).

    All meshes of the scene, with their node transforms, as one (colours only when every mesh has them).
    InputError naming the file when it is no GLB with triangles.
    """
    import trimesh

    p = Path(path)
    try:
        scene = trimesh.load(io.BytesIO(p.read_bytes()), file_type="glb", process=False, force="scene")
        placed = []  # (mesh, node transform); Scene.dump() would drop COLOR_0 kept beside a material
        for node in scene.graph.nodes_geometry:
            transform, name = scene.graph[node]
            mesh = scene.geometry[name]
            if isinstance(mesh, trimesh.Trimesh) and len(mesh.faces):
                placed.append((mesh, transform))
    except Exception as exc:  # trimesh raises many kinds (ValueError, KeyError, struct.error ...) on bad files
        raise InputError(f"not a readable GLB: {exc}", p) from exc
    if not placed:
        raise InputError("GLB holds no triangles", p)
    meshes = [m for m, _ in placed]
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])
    positions = np.concatenate([trimesh.transform_points(np.asarray(m.vertices), t) for m, t in placed])
    triangles = np.concatenate([np.asarray(m.faces) + o for m, o in zip(meshes, offsets)])
    parts = [_vertex_colors(m) for m in meshes]
    colors = None
    if all(c is not None for c in parts):
        colors = np.concatenate(parts)
        colors[:, :3] = LINEAR_TO_SRGB[colors[:, :3]]
    return (positions @ R_GLTF_MAP).astype(np.float32), triangles.astype(np.uint32), colors


def glb_json(path: str | Path) -> dict[str, Any]:
    """The JSON chunk of a GLB file; InputError naming it when it is not GLB 2.0."""
    p = Path(path)
    with open(p, "rb") as fh:
        head = fh.read(20)
        if len(head) < 20:
            raise InputError("not a GLB file (shorter than its header)", p)
        magic, version, _total, chunk_len, chunk_type = struct.unpack("<5I", head)
        if magic != GLB_MAGIC or chunk_type != JSON_CHUNK:
            raise InputError("not a GLB file (no glTF magic or no JSON chunk)", p)
        if version != 2:
            raise InputError(f"glTF version {version}, expected 2", p)
        raw = fh.read(chunk_len)
    if len(raw) < chunk_len:
        raise InputError("truncated GLB: JSON chunk shorter than its header says", p)
    try:
        return json.loads(raw)
    except ValueError as exc:
        raise InputError(f"GLB JSON chunk is not JSON: {exc}", p) from exc


def describe_glb(path: str | Path) -> dict[str, Any]:
    """`limrsf info` of a .glb: vertices (`points`), triangles, attributes (`properties`), up axis, generator."""
    p = Path(path)
    tree = glb_json(p)
    accessors = tree.get("accessors", [])
    points = triangles = 0
    attributes: list[str] = []
    try:
        for m in tree.get("meshes", []):
            for prim in m.get("primitives", []):
                attrs = prim.get("attributes", {})
                points += int(accessors[attrs["POSITION"]]["count"])
                n = accessors[prim["indices"]]["count"] if "indices" in prim else accessors[attrs["POSITION"]]["count"]
                triangles += int(n) // 3 if prim.get("mode", 4) == 4 else 0
                attributes += [a for a in attrs if a not in attributes]
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise InputError(f"GLB accessors do not match its meshes: {exc!r}", p) from exc
    asset = tree.get("asset", {})
    extras = asset.get("extras") if isinstance(asset.get("extras"), dict) else {}
    return {"kind": "glb", "path": str(p), "format": f"glTF {asset.get('version', '?')} binary", "frames": 1,
            "points": points, "triangles": triangles, "properties": attributes, "meshes": len(tree.get("meshes", [])),
            "materials": [m.get("alphaMode", "OPAQUE") for m in tree.get("materials", [])],
            "up_axis": extras.get("up_axis", "Y (glTF)"), "generator": asset.get("generator", "")}
