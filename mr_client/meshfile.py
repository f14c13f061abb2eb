"""The mesh to serve: the mesh stage's PLY (or a GLB), in our Z-up map frame, with the paper's look in its colours.

The look (paper Sec. 4.3): "the entire mesh is rendered with transparent texture, while the highlighted areas are
made slightly more transparent", the highlight in red. Blind vertices (PLY property `blind` != 0) become red with
opacity `mesh.glb_blind_alpha`, the others keep their colour with opacity `mesh.glb_alpha` (config). A mesh without `blind` is served
without highlight (its own colours, grey where it has none) and says so in its warnings.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limrsf.errors import InputError, LimrsfError
from limrsf.mesh.glb import paper_look
from limrsf.mr_client.glb import GLB_MAGIC, read_glb
from limrsf.ply import read_ply

GREY = 128  # a mesh without colours (as limrsf.mesh and fusion.uncolored_gray)
HEADSET_VERTICES = 100_000  # paper Sec. 4.3: past ~10,000 vertices the HoloLens 2 app may not load the mesh


@dataclass(frozen=True)
class ServedMesh:
    """What the server sends: positions (N, 3) float32 m (Z-up map frame), triangles (F, 3) uint32, rgba (N, 4)."""

    path: Path
    positions: np.ndarray
    triangles: np.ndarray
    rgba: np.ndarray
    blind: int | None  # blind vertices, None when the file has no `blind` property
    glb: bytes | None  # the GLB beside a PLY (the mesh stage's `mesh_simplified.glb`), served as is to the viewer
    warnings: tuple[str, ...] = ()


def _unit_colors(cols: dict[str, np.ndarray], names: tuple[str, ...]) -> np.ndarray | None:
    """Colour channels as uint8: integer properties as they are, float ones (0..1) scaled."""
    if not all(n in cols for n in names):
        return None
    out = []
    for n in names:
        c = cols[n]
        out.append(np.clip(np.round(c * 255), 0, 255) if c.dtype.kind == "f" else np.clip(c, 0, 255))
    return np.stack(out, axis=1).astype(np.uint8)


def _check_geometry(path: Path, positions: np.ndarray, triangles: np.ndarray | None) -> None:
    if triangles is None or len(triangles) == 0:
        raise InputError("not a mesh: it has no triangles (a point cloud? mesh it with `limrsf mesh`)", path)
    if len(positions) == 0:
        raise InputError("mesh has no vertices", path)
    if not np.isfinite(positions).all():
        raise InputError(f"{int((~np.isfinite(positions).all(axis=1)).sum())} vertices have NaN or infinite "
                         "coordinates", path)
    if triangles.min() < 0 or triangles.max() >= len(positions):
        raise InputError(f"triangle indices outside 0..{len(positions) - 1}", path)


def _read_ply_mesh(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None,
                                         np.ndarray | None]:
    try:
        cols, faces, _ = read_ply(path)
    except LimrsfError as exc:
        raise InputError(exc.message, exc.path or path) from exc
    except (ValueError, IndexError, KeyError) as exc:  # a header read_ply cannot make sense of
        raise InputError(f"malformed PLY: {exc}", path) from exc
    if not all(k in cols for k in ("x", "y", "z")):
        raise InputError(f"PLY vertices have no x, y, z (properties: {', '.join(cols) or 'none'})", path)
    positions = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float32)
    blind = cols["blind"] != 0 if "blind" in cols else None
    alpha = _unit_colors(cols, ("alpha",))
    return (positions, faces, _unit_colors(cols, ("red", "green", "blue")), blind,
            None if alpha is None else alpha[:, 0])


def read_mesh(path: str | Path, mesh_alpha: float, blind_alpha: float) -> ServedMesh:
    """Read a mesh PLY (x, y, z, red, green, blue, density, blind) or a GLB; InputError naming it when it is none."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no such mesh file" if not p.exists() else "is not a file", p)
    with open(p, "rb") as fh:
        is_glb = fh.read(4) == GLB_MAGIC.to_bytes(4, "little")
    warnings: list[str] = []
    glb = None
    if is_glb:
        positions, faces, rgba_in = read_glb(p)
        rgb, blind, alpha = (None, None, None) if rgba_in is None else (rgba_in[:, :3], None, rgba_in[:, 3])
        glb = p.read_bytes()
    else:
        positions, faces, rgb, blind, alpha = _read_ply_mesh(p)
        beside = p.with_suffix(".glb")
        if beside.is_file():
            glb = beside.read_bytes()
            if glb[:4] != GLB_MAGIC.to_bytes(4, "little"):
                warnings.append(f"{beside} is not a GLB; the viewer gets one made from {p.name}")
                glb = None
    _check_geometry(p, positions, faces)
    if blind is None:
        warnings.append(f"{p}: no `blind` property, so no highlight (a mesh from `limrsf mesh` has one)")
    if rgb is None:
        warnings.append(f"{p}: no vertex colours, served grey")
        rgb = np.full((len(positions), 3), GREY, np.uint8)
    if len(positions) > HEADSET_VERTICES:
        warnings.append(f"{p}: {len(positions):,} vertices; the paper's HoloLens 2 app shows about 10,000 "
                        "(limrsf mesh --target-vertices)")
    rgba = paper_look(rgb, blind, mesh_alpha, blind_alpha, alpha)
    return ServedMesh(p, positions, faces.astype(np.uint32), rgba, None if blind is None else int(blind.sum()), glb,
                      tuple(warnings))
