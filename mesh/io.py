"""Reading the input cloud (any PLY with x, y, z) and writing meshes as binary PLY.

Used where present: colours (`red`, `green`, `blue`, or `r`, `g`, `b`; 0-255, or 0-1 floats), normals (`nx`, `ny`,
`nz`), `view_count` and `point_count` (limrsf colorize writes both). Points with NaN or infinite coordinates are
dropped (organised clouds mark missing returns so) and said so.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from limrsf.errors import MeshError, require_file
from limrsf.mesh.types import Cloud, Mesh
from limrsf.ply import read_ply, write_ply

MILLIMETRE_EXTENT_M = 1000.0  # a room-scale cloud wider than this is most likely not in metres


def file_digest(path: str | Path) -> str:
    """`sha256:<hex>` of a file's bytes, read in blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return f"sha256:{h.hexdigest()}"


def _colors(v: dict[str, np.ndarray]) -> np.ndarray | None:
    for names in (("red", "green", "blue"), ("r", "g", "b")):
        if all(n in v for n in names):
            rgb = np.stack([v[n] for n in names], axis=1)
            if np.issubdtype(rgb.dtype, np.floating) and np.nanmax(rgb, initial=0.0) <= 1.0:
                rgb = rgb * 255.0  # colours as 0-1 floats (some tools write them so)
            return np.clip(np.nan_to_num(rgb), 0, 255).round().astype(np.uint8)
    return None


def read_cloud(path: str | Path, warnings: list[str] | None = None) -> Cloud:
    """Read a PLY point cloud; MeshError (naming the file) when it has no usable points. Problems that still
    leave a mesh to make (no colours, dropped non-finite points, a cloud not in metres) go to `warnings`."""
    p = require_file(path, "PLY file")
    vert, _, _ = read_ply(p)
    return cloud_from_columns(vert, warnings, p)


def cloud_from_columns(vert: dict[str, np.ndarray], warnings: list[str] | None = None,
                       path: Path | None = None) -> Cloud:
    """The Cloud of a PLY's vertex columns (as `read_ply` gives them, or `fusion.VoxelMap.columns`), checked as
    `read_cloud` checks a file's; errors name `path` when given."""
    warnings = warnings if warnings is not None else []
    if not {"x", "y", "z"} <= vert.keys():
        raise MeshError("not a point cloud: the PLY has no x, y, z vertex properties", path)
    xyz = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64)
    if len(xyz) == 0:
        raise MeshError("the cloud has no points", path)
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.all():
        if not finite.any():
            raise MeshError(f"all {len(xyz)} points have NaN or infinite coordinates", path)
        warnings.append(f"dropped {int((~finite).sum())} of {len(xyz)} points with NaN or infinite coordinates")
    rgb = _colors(vert)
    if rgb is None:
        warnings.append("the cloud has no colours (red, green, blue): the mesh is grey")
    normals = None
    if {"nx", "ny", "nz"} <= vert.keys():
        n = np.stack([vert["nx"], vert["ny"], vert["nz"]], axis=1).astype(np.float64)
        length = np.sqrt(np.einsum("ij,ij->i", n, n))
        ok = np.isfinite(length) & (length > 0.5)
        if ok.all() or ok[finite].all():
            normals = n / length[:, None]
        else:
            warnings.append("the cloud's normals (nx, ny, nz) are not all unit vectors: estimated anew")
    counts = {k: vert[k].astype(np.int64) for k in ("view_count", "point_count") if k in vert}
    cloud = Cloud(xyz, rgb, normals, counts.get("view_count"), counts.get("point_count"))
    cloud = cloud if finite.all() else cloud.select(finite)
    if cloud.extent_m > MILLIMETRE_EXTENT_M:
        warnings.append(f"the cloud spans {cloud.extent_m:,.0f} m: is it in millimetres? limrsf works in metres "
                        "(scale it by 0.001)")
    return cloud


def write_mesh_ply(path: str | Path, mesh: Mesh, comments: tuple[str, ...] = ()) -> None:
    """Binary PLY: x, y, z, red, green, blue (grey 128 without colours), then every per-vertex property."""
    rgb = mesh.colors if mesh.colors is not None else np.full((mesh.n_vertices, 3), 128, np.uint8)
    cols: dict[str, np.ndarray] = {
        "x": mesh.vertices[:, 0].astype(np.float32), "y": mesh.vertices[:, 1].astype(np.float32),
        "z": mesh.vertices[:, 2].astype(np.float32),
        "red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2],
    }
    for name, values in mesh.properties.items():
        v = np.asarray(values)
        cols[name] = v.astype(np.uint8) if v.dtype == bool else v.astype(np.float32) if v.dtype.kind == "f" else v
    write_ply(path, cols, mesh.triangles, comments=comments)


def read_mesh_ply(path: str | Path) -> Mesh:
    """A mesh written by `write_mesh_ply` (or any triangle PLY): properties other than x, y, z and colours kept."""
    p = require_file(path, "PLY file")
    vert, faces, _ = read_ply(p)
    if faces is None or not {"x", "y", "z"} <= vert.keys():
        raise MeshError("not a triangle mesh: needs x, y, z and faces", p)
    xyz = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64)
    skip = {"x", "y", "z", "red", "green", "blue"}
    return Mesh(xyz, faces.astype(np.int64), _colors(vert), {k: v for k, v in vert.items() if k not in skip})
