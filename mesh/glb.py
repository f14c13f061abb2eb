"""The headset mesh as GLB (glTF 2.0 binary), written by trimesh, with the paper's look (Sec. 4.3): the one GLB
writer of the project (the mesh stage's `mesh_simplified.glb` and what `limrsf serve` sends the WebXR viewer).

The look: the whole mesh semi-transparent (vertex colour alpha `alpha`), blind vertices red and more transparent
(`blind_alpha`); one double-sided, unlit-looking PBR material (metallic 0, roughness 1) with `alphaMode: BLEND`
multiplies the vertex colours (COLOR_0, RGBA).

Colours: COLOR_0 is linear RGB by the glTF spec, PLY colours are sRGB: converted on the way in (and back by
`limrsf.mr_client.glb.read_glb`); alpha is not gamma-encoded and stays as it is.

Frames: glTF is Y-up (+Y up, +Z forward, right-handed, metres); limrsf's map frame is Z-up. Vertices are
rotated -90 degrees about X, glTF (x, y, z) = map (x, z, -y), and the file's `asset.extras` says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from limrsf import __version__
from limrsf.fileio import write_bytes
from limrsf.mesh.types import Mesh

BLIND_RGB = (255, 0, 0)
# glTF (x, y, z) = R @ map (x, y, z)
R_GLTF_MAP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
FRAME_NOTE = ("converted from the limrsf map frame (Z up, metres) to glTF's Y up: glTF (x, y, z) = map (x, z, -y), "
              "a -90 degree rotation about X")
ASSET_EXTRAS = {"frame": FRAME_NOTE, "up_axis": "Y", "source_frame": "limrsf map frame, Z up, metres", "units": "m",
                "color_space": "COLOR_0 linear (converted from sRGB)"}


def _srgb_lut() -> tuple[np.ndarray, np.ndarray]:
    s = np.arange(256) / 255.0
    to_linear = np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)
    to_srgb = np.where(s <= 0.0031308, s * 12.92, 1.055 * s ** (1 / 2.4) - 0.055)
    return np.round(to_linear * 255).astype(np.uint8), np.round(to_srgb * 255).astype(np.uint8)


SRGB_TO_LINEAR, LINEAR_TO_SRGB = _srgb_lut()  # uint8 -> uint8 lookup tables


def highlight_colors(mesh: Mesh, blind: np.ndarray) -> np.ndarray:
    """(V, 3) uint8 sRGB: the mesh's colours (grey without), blind vertices red."""
    rgb = mesh.colors.copy() if mesh.colors is not None else np.full((mesh.n_vertices, 3), 128, np.uint8)
    rgb[np.asarray(blind, bool)] = BLIND_RGB
    return rgb


def paper_look(rgb: np.ndarray, blind: np.ndarray | None, alpha: float, blind_alpha: float,
               file_alpha: np.ndarray | None = None) -> np.ndarray:
    """(N, 4) uint8 RGBA of (N, 3) uint8 sRGB colours: blind vertices red at `blind_alpha`, the others their colour
    at `alpha` (fractions). Without `blind`, a file's own per-vertex alpha `file_alpha` (N,) is kept if given."""
    rgba = np.empty((len(rgb), 4), np.uint8)
    rgba[:, :3] = rgb
    rgba[:, 3] = round(alpha * 255) if file_alpha is None or blind is not None else file_alpha
    if blind is not None:
        blind = np.asarray(blind, bool)
        rgba[blind, :3] = BLIND_RGB
        rgba[blind, 3] = round(blind_alpha * 255)
    return rgba


def encode_glb(positions: np.ndarray, triangles: np.ndarray, rgba: np.ndarray,
               extras: dict[str, Any] | None = None) -> bytes:
    """GLB bytes of a mesh in the map frame: positions (N, 3) m, triangles (F, 3), rgba (N, 4) uint8 sRGB + alpha;
    `extras` are added to the file's `asset.extras`."""
    import trimesh
    from trimesh.exchange.gltf import export_glb

    colors = np.asarray(rgba, np.uint8).copy()
    colors[:, :3] = SRGB_TO_LINEAR[colors[:, :3]]
    tm = trimesh.Trimesh(np.asarray(positions, np.float64) @ R_GLTF_MAP.T, np.asarray(triangles, np.int64),
                         vertex_colors=colors, process=False, validate=False)

    def finish(tree: dict) -> None:
        tree["asset"] = {"version": "2.0", "generator": f"limrsf {__version__} (trimesh {trimesh.__version__})",
                         "extras": {**ASSET_EXTRAS, **(extras or {})}}
        tree["materials"] = [{
            "name": "limrsf_highlight", "alphaMode": "BLEND", "doubleSided": True,
            "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0,
                                     "roughnessFactor": 1.0},
        }]
        for m in tree.get("meshes", []):
            for p in m["primitives"]:
                p["material"] = 0

    return export_glb(trimesh.Scene(tm), include_normals=False, tree_postprocessor=finish)


def glb_bytes(mesh: Mesh, blind: np.ndarray, alpha: float, blind_alpha: float) -> bytes:
    """The GLB file's bytes for `mesh` (map frame) with `blind` (V,) vertices highlighted."""
    blind = np.asarray(blind, bool)
    rgb = mesh.colors if mesh.colors is not None else np.full((mesh.n_vertices, 3), 128, np.uint8)
    return encode_glb(mesh.vertices, mesh.triangles, paper_look(rgb, blind, alpha, blind_alpha),
                      {"blind_vertices": int(blind.sum()), "look": "semi-transparent; blind spots red, more transparent"})


def write_glb(path: str | Path, mesh: Mesh, blind: np.ndarray, alpha: float, blind_alpha: float) -> None:
    """Write `glb_bytes` atomically."""
    write_bytes(path, glb_bytes(mesh, blind, alpha, blind_alpha))
