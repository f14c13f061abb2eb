"""The synthetic lab: an indoor room like the paper's MEIC laboratory (Sec. 4.1), with known blind spots.

About 12 x 10 m (120 m^2) under a 3 m ceiling: walls, floor, ceiling, pillars, desks with modesty panels,
shelves standing a hand's width off a wall, a door, posters, boxes, a robot-arm-like stack and a walled-off
nook. The handheld path loops through the open middle and never approaches the nook, never looks behind the
shelves or under the desks, and never sees the shelf tops (above the rig): those are the true blind spots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limrsf.config import SimConfig
from limrsf.datasets.scene import Scene, SceneBuilder
from limrsf.datasets.textures import Material as M


@dataclass(frozen=True)
class Room:
    scene: Scene
    waypoints_xy: np.ndarray  # (K, 2) closed walking loop, map frame
    length_m: float
    width_m: float
    height_m: float


def _wall(b: SceneBuilder, p0, p1, height: float, inward, material: M, obj: int) -> None:
    """Vertical quad on the floor segment p0-p1, facing `inward` (a 2-vector)."""
    p0, p1 = np.array([*p0, 0.0]), np.array([*p1, 0.0])
    eu, ev = p1 - p0, np.array([0.0, 0.0, height])
    if np.dot(np.cross(eu, ev)[:2], inward) < 0:
        p0, p1 = p1, p0
        eu = -eu
    b.quad(p0, eu, ev, material, obj)


def _desk(b: SceneBuilder, x: float, y: float, yaw: float, name: str, panel: bool = True) -> None:
    """Desk 1.4 x 0.7 m, top at 0.75 m; the modesty panel on its local -y side hides the floor beneath."""
    o = b.new_object(name)
    c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
    R = np.array([[c, -s], [s, c]])
    b.box((x, y, 0.735), (1.4, 0.7, 0.03), yaw, M.WOOD, o)
    for lx, ly in ((-0.66, -0.31), (0.66, -0.31), (-0.66, 0.31), (0.66, 0.31)):
        px, py = np.array([x, y]) + R @ np.array([lx, ly])
        b.box((px, py, 0.36), (0.04, 0.04, 0.72), yaw, M.METAL, o, skip=("bottom", "top"))
    if panel:
        px, py = np.array([x, y]) + R @ np.array([0.0, -0.33])
        b.box((px, py, 0.47), (1.28, 0.02, 0.48), yaw, M.WOOD, o, skip=("top",))


def _shelf(b: SceneBuilder, x: float, y: float, yaw: float, name: str, height: float = 2.0) -> None:
    """Shelf unit 1.0 wide, 0.4 deep; books face its local +x side."""
    o = b.new_object(name)
    b.box((x, y, height / 2), (0.4, 1.0, height), yaw, M.METAL, o, skip=("bottom",), materials={"+x": M.BOOKS})


def _box(b: SceneBuilder, x, y, z0, size, yaw, name) -> None:
    o = b.new_object(name)
    b.box((x, y, z0 + size[2] / 2), size, yaw, M.BOX, o, skip=("bottom",))


def _poster(b: SceneBuilder, origin, edge_u, edge_v, name) -> None:
    b.quad(origin, edge_u, edge_v, M.POSTER, b.new_object(name), element_size=0.1)


def build_room(cfg: SimConfig, small: bool = False, seed: int = 0) -> Room:
    """Build the lab (or the small 6 x 5 m room with `small`); `seed` jitters boxes and colours."""
    rng = np.random.default_rng(seed)
    L = cfg.small_room_length_m if small else cfg.room_length_m
    W = cfg.small_room_width_m if small else cfg.room_width_m
    H = cfg.ceiling_height_m
    b = SceneBuilder(cfg.element_size_m)

    b.quad((0, 0, 0), (L, 0, 0), (0, W, 0), M.FLOOR, b.new_object("floor"))
    b.quad((0, 0, H), (0, W, 0), (L, 0, 0), M.CEILING, b.new_object("ceiling"))
    _wall(b, (0, 0), (L, 0), H, (0, 1), M.WALL, b.new_object("wall_south"))
    _wall(b, (L, 0), (L, W), H, (-1, 0), M.WALL, b.new_object("wall_east"))
    _wall(b, (L, W), (0, W), H, (0, -1), M.WALL, b.new_object("wall_north"))
    _wall(b, (0, W), (0, 0), H, (1, 0), M.WALL, b.new_object("wall_west"))

    # Door on the north wall, near the west corner.
    door = b.new_object("door")
    b.box((0.2 * L + 0.45, W - 0.02, 1.05), (0.9, 0.04, 2.1), 0, M.DOOR, door, skip=("+y", "bottom"))

    # Pillars in a row across the middle, inside the walking loop.
    pillar_x = [L / 2] if small else [L / 3, 2 * L / 3]
    for k, px in enumerate(pillar_x):
        b.box((px, 0.46 * W, H / 2), (0.5, 0.5, H), 0, M.CONCRETE, b.new_object(f"pillar_{k}"), skip=("top", "bottom"))

    # Desks along the south wall, panels towards the room.
    desk_x = [0.35 * L] if small else [0.2 * L, 0.2 * L + 1.6, 0.55 * L, 0.55 * L + 1.6]
    for k, dx in enumerate(desk_x):
        _desk(b, dx, 0.45, 180.0, f"desk_{k}")
        _box(b, dx + rng.uniform(-0.3, 0.3), 0.35, 0.75, (0.5, 0.2, 0.35), rng.uniform(-10, 10), f"monitor_{k}")
    # Shelves a hand's width (0.15 m) off the west wall: the wall behind them is never seen.
    shelf_y = [0.4 * W] if small else [0.3 * W, 0.3 * W + 1.05, 0.6 * W]
    for k, sy in enumerate(shelf_y):
        _shelf(b, 0.15 + 0.2, sy, 0.0, f"shelf_{k}")

    # Posters on the east and north walls, 5 mm proud of the paint.
    for k, py in enumerate([0.25 * W, 0.5 * W] if not small else [0.3 * W]):
        _poster(b, (L - 0.005, py + 0.6, 1.2), (0, -0.6, 0), (0, 0, 0.8), f"poster_east_{k}")
    _poster(b, (0.5 * L, W - 0.005, 1.1), (0.7, 0, 0), (0, 0, 0.9), "poster_north")

    # Boxes on the floor by the east wall, and a robot-arm-like stack.
    for k in range(2 if small else 5):
        size = rng.uniform([0.3, 0.3, 0.25], [0.6, 0.5, 0.6])
        _box(b, L - 0.45, 0.15 * W + k * 0.75, 0.0, size, rng.uniform(-20, 20), f"box_{k}")
    arm = b.new_object("robot_arm")
    ax, ay = (0.6 * L, 0.75 * W) if not small else (0.75 * L, 0.75 * W)
    b.box((ax, ay, 0.2), (0.4, 0.4, 0.4), 15, M.METAL, arm, skip=("bottom",))
    b.box((ax, ay, 0.7), (0.15, 0.15, 0.6), 15, M.BOX, arm, skip=("bottom",))
    b.box((ax + 0.15, ay + 0.05, 1.05), (0.45, 0.12, 0.12), 15, M.BOX, arm)

    # A nook walled off by a partition in the north-east corner; the walk never goes near its mouth.
    nook_w, nook_d = (0.25 * L, 0.25 * W)
    part = b.new_object("partition")
    b.box((L - nook_w / 2, W - nook_d, 1.1), (nook_w, 0.08, 2.2), 0, M.WALL, part, skip=("bottom",))
    side = nook_d - 0.9  # leaves a 0.9 m opening by the north wall, facing away from the walk
    b.box((L - nook_w, W - nook_d + side / 2, 1.1), (0.08, side, 2.2), 0, M.WALL, part, skip=("bottom",))
    _box(b, L - 0.4, W - 0.4, 0.0, (0.5, 0.5, 1.2), 0, "nook_cabinet")

    waypoints = np.array(
        [
            (0.22 * L, 0.22 * W), (0.5 * L, 0.19 * W), (0.76 * L, 0.23 * W), (0.79 * L, 0.45 * W),
            (0.74 * L, 0.68 * W), (0.5 * L, 0.71 * W), (0.23 * L, 0.68 * W), (0.19 * L, 0.45 * W),
        ]
    )
    return Room(b.build(), waypoints, L, W, H)
