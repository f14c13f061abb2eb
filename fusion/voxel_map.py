"""The colourised map: one point per voxel and surface side, fused colours, view counts, bounded memory.

Observations (one per LiDAR return, with a colour and weight where a camera saw it) are queued and merged into
the map in batches, vectorised over integer voxel keys: a hash table of keys (open addressing, probed for a whole
batch at once) gives each observation its voxel, np.bincount adds them up, np.unique only sorts the keys that
are new. A voxel keeps the sums
of its points (centroid), normals, intensities, weighted colours and weights, the number of frames that
coloured it (`view_count`), and for `best_view` the colour of its best view. Memory grows with the scanned
surface (voxels), not with the length of the recording.

Sides: a voxel on a thin wall, door or board may hold both of its faces. With `separate_sides`, observations
whose (sensor-facing) normal points against the voxel's mean normal go to a twin voxel, so the two faces keep
their own point and colour.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from limrsf.errors import ConfigError, FusionError
from limrsf.fusion.colorize import FrameColors, check_method
from limrsf.ply import write_ply

SIDE_COS = 0.5  # cos(60 deg): an observation is of the other face when its normal is > 120 deg off the voxel's
KEY_BITS = 20  # per axis: +-2^19 voxels (26 km at 5 cm)
_OFF = 1 << (KEY_BITS - 1)
_MASK = (1 << KEY_BITS) - 1


def voxel_keys(points: np.ndarray, voxel_size_m: float) -> np.ndarray:
    """(N,) int64 keys of the voxels holding (N, 3) points, lowest bit 0 (the side bit); FusionError if out of range."""
    ijk = np.floor(np.asarray(points) / voxel_size_m).astype(np.int64)
    if len(ijk) and (ijk.min() < -_OFF or ijk.max() >= _OFF):
        raise FusionError(f"map extends beyond +-{_OFF * voxel_size_m / 1000:.0f} km from the origin at voxel size "
                          f"{voxel_size_m} m (bad poses, or choose a coarser fusion.voxel_size_m)")
    ijk += _OFF
    return (ijk[:, 0] << (2 * KEY_BITS + 1)) | (ijk[:, 1] << (KEY_BITS + 1)) | (ijk[:, 2] << 1)


def key_centres(keys: np.ndarray, voxel_size_m: float) -> np.ndarray:
    """(N, 3) centres of the voxels of `keys` (the side bit ignored)."""
    k = np.asarray(keys, np.int64)
    ijk = np.stack([(k >> (2 * KEY_BITS + 1)) & _MASK, (k >> (KEY_BITS + 1)) & _MASK, (k >> 1) & _MASK], axis=1) - _OFF
    return (ijk + 0.5) * voxel_size_m


class KeyIndex:
    """Vectorised open-addressing hash table from int64 keys (>= 0) to dense indices 0, 1, 2, ...

    Linear probing for a whole batch of keys per step. Keys claim empty slots by plain fancy assignment (the
    last write of several wins) and read back whether they got it, so inserting needs no sort.
    """

    EMPTY = -1

    def __init__(self, capacity: int = 1 << 16) -> None:
        self._alloc(max(int(capacity), 16))
        self.n = 0

    def _alloc(self, capacity: int) -> None:
        bits = int(np.ceil(np.log2(capacity)))
        self.bits, self.mask = bits, (1 << bits) - 1
        self.slot_key = np.full(1 << bits, self.EMPTY, np.int64)
        self.slot_val = np.full(1 << bits, -1, np.int64)

    def _hash(self, keys: np.ndarray) -> np.ndarray:
        h = keys.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)  # Fibonacci hashing, wraps mod 2^64
        return (h >> np.uint64(64 - self.bits)).astype(np.int64)

    def lookup(self, keys: np.ndarray) -> np.ndarray:
        """Index of each key, -1 where absent."""
        keys = np.asarray(keys, np.int64)
        out = np.full(len(keys), -1, np.int64)
        active = np.arange(len(keys))
        slot = self._hash(keys)
        while len(active):
            k = self.slot_key[slot]
            hit = k == keys[active]
            out[active[hit]] = self.slot_val[slot[hit]]
            more = ~hit & (k != self.EMPTY)
            active, slot = active[more], (slot[more] + 1) & self.mask
        return out

    def _claim(self, keys: np.ndarray) -> np.ndarray:
        """Slot of each key (duplicates allowed), claiming empty slots for keys not in the table."""
        out = np.empty(len(keys), np.int64)
        pending = np.arange(len(keys))
        slot = self._hash(keys)
        while len(pending):
            kk = keys[pending]
            empty = self.slot_key[slot] == self.EMPTY
            self.slot_key[slot[empty]] = kk[empty]
            done = self.slot_key[slot] == kk  # ours, an identical key's of this batch, or there already
            out[pending[done]] = slot[done]
            pending, slot = pending[~done], (slot[~done] + 1) & self.mask
        return out

    def get_or_add(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(index of each key, the keys new to the table in the order of their new indices)."""
        keys = np.asarray(keys, np.int64)
        idx = self.lookup(keys)
        miss = np.flatnonzero(idx < 0)
        if len(miss) == 0:
            return idx, np.zeros(0, np.int64)
        if 2 * (self.n + len(miss)) > len(self.slot_key):
            # Grown by the distinct new keys: a batch's many returns per voxel would size it for every return
            # (64 MB for an 8 MB map of one walk)
            need = self.n + len(np.unique(keys[miss]))
            if 2 * need > len(self.slot_key):
                self._grow(need)
        slots = self._claim(keys[miss])
        fresh = np.zeros(len(self.slot_key), bool)
        fresh[slots] = True
        fresh &= self.slot_val < 0
        new_slots = np.flatnonzero(fresh)
        self.slot_val[new_slots] = self.n + np.arange(len(new_slots))
        self.n += len(new_slots)
        idx[miss] = self.slot_val[slots]
        return idx, self.slot_key[new_slots]

    def _grow(self, need: int) -> None:
        used = self.slot_key != self.EMPTY
        keys, vals = self.slot_key[used], self.slot_val[used]
        self._alloc(4 * need)
        self.slot_val[self._claim(keys)] = vals


def _grow_rows(a: np.ndarray, n: int) -> np.ndarray:
    if len(a) >= n:
        return a
    out = np.zeros((max(n, 2 * len(a)),) + a.shape[1:], a.dtype)
    out[: len(a)] = a
    return out


class VoxelMap:
    """Accumulates frames (map-frame points, normals, intensities and their colours) into voxels."""

    _FIELDS = (("xyz_sum", (3,), np.float64), ("count", (), np.int64), ("normal_sum", (3,), np.float64),
               ("intensity_sum", (), np.float64), ("weight_sum", (), np.float64), ("rgb_sum", (3,), np.float64),
               ("views", (), np.int64), ("best_weight", (), np.float32), ("best_rgb", (3,), np.float32),
               ("keys", (), np.int64))

    def __init__(self, voxel_size_m: float, method: str = "inverse_variance", separate_sides: bool = True,
                 merge_rows: int = 1_000_000, background: bool = True) -> None:
        """`background`: merge batches in a worker thread while the caller colourises the next frames (numpy's
        gathers and bincounts release the GIL); batches are still merged one after another, in order."""
        if voxel_size_m <= 0:
            raise ConfigError(f"voxel size must be positive, got {voxel_size_m}")
        self.voxel_size = float(voxel_size_m)
        self.method = check_method(method)
        self.separate_sides = bool(separate_sides)
        self.merge_rows = max(int(merge_rows), 1)
        self.index = KeyIndex()
        self._data = {name: np.zeros((0,) + shape, dt) for name, shape, dt in self._FIELDS}
        self._pending: list[tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...] | None]] = []
        self._pending_rows = 0
        self._worker: ThreadPoolExecutor | None = ThreadPoolExecutor(1, "voxel-merge") if background else None
        self._job: Future | None = None
        self.frames = 0
        self.observations = 0

    def _col(self, name: str) -> np.ndarray:
        return self._data[name][: self.index.n]

    # ---- input ------------------------------------------------------------------------------------------

    def add(self, points: np.ndarray, normals: np.ndarray | None = None, intensity: np.ndarray | None = None,
            colors: FrameColors | None = None) -> None:
        """Queue one frame: (N, 3) map-frame points, their normals and intensities, and their colours if any."""
        p = np.asarray(points)
        n = len(p)
        if n == 0:
            return
        keys = voxel_keys(p, self.voxel_size)
        nrm = np.zeros((n, 3), np.float32) if normals is None else np.asarray(normals, np.float32)
        inten = np.zeros(n, np.float32) if intensity is None else np.asarray(intensity, np.float32)
        col = None
        if colors is not None and len(colors.index):
            col = (self._pending_rows + np.asarray(colors.index, np.int64), np.asarray(colors.weight, np.float32),
                   np.asarray(colors.rgb, np.float32), np.full(len(colors.index), self.frames, np.int32))
        self._pending.append(((keys, p.astype(np.float32), nrm, inten), col))
        self._pending_rows += n
        self.frames += 1
        self.observations += n
        if self._pending_rows >= self.merge_rows:
            self._submit()

    # ---- merging ----------------------------------------------------------------------------------------

    def _voxels(self, keys: np.ndarray, nrm: np.ndarray) -> np.ndarray:
        """Voxel index of each observation, new voxels created; with sides, opposed normals go to the twin.

        A voxel's reference normal is the sum of the normals merged into it so far, this batch's included.
        """
        idx, new = self.index.get_or_add(keys)
        self._new(new)
        if not self.separate_sides:
            return idx
        K = self.index.n
        ref = self._col("normal_sum").copy()
        for k in range(3):
            ref[:, k] += np.bincount(idx, weights=nrm[:, k], minlength=K)
        r = np.take(ref.astype(np.float32), idx, axis=0)
        # The other face: normal more than 120 degrees off the reference (noisy normals near 90 stay put).
        back = np.einsum("ij,ij->i", nrm, r) < -SIDE_COS * np.sqrt(np.einsum("ij,ij->i", r, r))
        if back.any():
            idx_back, new = self.index.get_or_add(keys[back] | 1)
            self._new(new)
            idx[back] = idx_back
        return idx

    def _new(self, new_keys: np.ndarray) -> None:
        if len(new_keys) == 0:
            return
        n = self.index.n
        for name in self._data:
            self._data[name] = _grow_rows(self._data[name], n)
        self._data["keys"][n - len(new_keys): n] = new_keys

    def _wait(self) -> None:
        if self._job is not None:
            job, self._job = self._job, None
            job.result()  # re-raises what the merge raised

    def _submit(self) -> None:
        """Hand the queued frames to the merge (in the worker thread, after the previous batch)."""
        batch, self._pending, self._pending_rows = self._pending, [], 0
        self._wait()
        if not batch:
            return
        if self._worker is None:
            self._merge_batch(batch)
        else:
            self._job = self._worker.submit(self._merge_batch, batch)

    def merge(self) -> None:
        """Merge every queued frame into the voxels and wait for it."""
        self._submit()
        self._wait()

    def _merge_batch(self, batch: list) -> None:
        keys, p, nrm, inten = (np.concatenate(c) for c in zip(*(g for g, _ in batch)))
        colored = [c for _, c in batch if c is not None]
        idx = self._voxels(keys, nrm)
        K = self.index.n
        d = {name: self._col(name) for name in self._data}

        def add(name: str, at: np.ndarray, vals: np.ndarray, col: int | None = None) -> None:
            target = d[name] if col is None else d[name][:, col]
            target += np.bincount(at, weights=vals, minlength=K)

        for k in range(3):
            add("xyz_sum", idx, p[:, k], k)
            add("normal_sum", idx, nrm[:, k], k)
        d["count"] += np.bincount(idx, minlength=K)
        add("intensity_sum", idx, inten)
        if not colored:
            return
        row, w, rgb, frame = (np.concatenate(c) for c in zip(*colored))
        ci = idx[row]
        add("weight_sum", ci, w)
        for k in range(3):
            add("rgb_sum", ci, w * rgb[:, k], k)
        f0 = frame.astype(np.int64) - int(frame.min())
        span = int(f0.max()) + 1
        pairs = np.sort(ci * span + f0)  # each frame counts once per voxel
        pairs = pairs[np.diff(pairs, prepend=-1) != 0]
        d["views"] += np.bincount(pairs // span, minlength=K)
        if self.method == "best_view":
            best = d["best_weight"]
            np.maximum.at(best, ci, w)
            top = np.flatnonzero(w >= best[ci])
            d["best_rgb"][ci[top]] = rgb[top]

    # ---- output -----------------------------------------------------------------------------------------

    def __len__(self) -> int:
        self.merge()
        return self.index.n

    @property
    def keys(self) -> np.ndarray:
        self.merge()
        return self._col("keys")

    @property
    def views(self) -> np.ndarray:
        self.merge()
        return self._col("views")

    @property
    def count(self) -> np.ndarray:
        self.merge()
        return self._col("count")

    def points(self) -> np.ndarray:
        """(M, 3) voxel centroids (mean of their points)."""
        self.merge()
        return self._col("xyz_sum") / np.maximum(self._col("count"), 1)[:, None]

    def colors(self) -> tuple[np.ndarray, np.ndarray]:
        """((M, 3) float fused colours 0-255, (M,) bool coloured)."""
        self.merge()
        if self.method == "best_view":
            return self._col("best_rgb").astype(np.float64), self._col("best_weight") > 0
        ws = self._col("weight_sum")
        ok = ws > 0
        return self._col("rgb_sum") / np.where(ok, ws, 1.0)[:, None], ok

    def normals(self) -> np.ndarray:
        """(M, 3) unit normals: the mean of the voxel's returns' normals (each facing its frame's sensor)."""
        self.merge()
        n = self._col("normal_sum")
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def columns(self, uncolored_gray: int = 128, only_colored: bool = False, normals: bool = False
                ) -> dict[str, np.ndarray]:
        """PLY vertex columns: x, y, z, [nx, ny, nz,] red, green, blue, view_count, intensity, point_count.

        Column by column, without (M, 3) temporaries: a live snapshot of the lab's 0.75 M voxels took 0.18 s of the
        loop's thread that way, 0.05 s this way (the same values)."""
        self.merge()
        count = self._col("count")
        n_obs = np.maximum(count, 1).astype(np.float64)
        ws = self._col("weight_sum")
        ok = self._col("best_weight") > 0 if self.method == "best_view" else ws > 0
        keep = np.flatnonzero(ok) if only_colored else slice(None)
        cols = {a: (self._col("xyz_sum")[keep, i] / n_obs[keep]).astype(np.float32) for i, a in enumerate("xyz")}
        if normals:
            nsum = self._col("normal_sum")[keep]
            length = np.maximum(np.sqrt(np.einsum("ij,ij->i", nsum, nsum)), 1e-12)
            cols.update({f"n{a}": (nsum[:, i] / length).astype(np.float32) for i, a in enumerate("xyz")})
        seen = ok[keep]
        if self.method == "best_view":
            rgb, scale = self._col("best_rgb")[keep], None
        else:
            rgb, scale = self._col("rgb_sum")[keep], np.where(seen, ws[keep], 1.0)
        for i, a in enumerate(("red", "green", "blue")):
            c = rgb[:, i] if scale is None else rgb[:, i] / scale
            c8 = np.clip(np.rint(c), 0, 255).astype(np.uint8)
            c8[~seen] = uncolored_gray
            cols[a] = c8
        cols["view_count"] = self._col("views")[keep].astype(np.uint32)
        cols["intensity"] = (self._col("intensity_sum")[keep] / n_obs[keep]).astype(np.float32)
        cols["point_count"] = count[keep].astype(np.uint32)
        return cols

    def write_ply(self, path: str | Path, uncolored_gray: int = 128, comments: tuple[str, ...] = ()) -> int:
        """Write the map as a binary PLY (CloudCompare shows view_count etc. as scalar fields); return its points."""
        cols = self.columns(uncolored_gray)
        write_ply(path, cols, comments=comments)
        return len(cols["x"])
