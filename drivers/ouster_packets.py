"""Numpy encoder and decoder of Ouster lidar UDP packets, and assembly of packets into frames.

Profiles: LEGACY, RNG19_RFL8_SIG16_NIR16 and RNG19_RFL8_SIG16_NIR16_DUAL with the STANDARD 32-byte header
(reference notes, section 2; offsets cross-checked against ouster-sdk 1.0.1 `PacketFormat`). Everything works
on whole arrays of packets through structured dtypes: a batch of N packets is one (N, packet_size) uint8 array.
Decoded per-pixel fields are (N, H, C) arrays, the SDK's `PacketFormat.packet_field` layout per packet
(C = columns per packet), in the SDK's dtypes.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from limrsf.drivers import ouster_geometry
from limrsf.drivers.ouster_meta import OusterMeta
from limrsf.errors import LimrsfError
from limrsf.frames import LidarFrame

LEGACY = "LEGACY"
SINGLE = "RNG19_RFL8_SIG16_NIR16"
DUAL = "RNG19_RFL8_SIG16_NIR16_DUAL"
LEGACY_ENCODER_TICKS = 90112  # encoder counts per revolution in LEGACY packets
LEGACY_STATUS_VALID = 0xFFFFFFFF

# Per-pixel fields: name -> (byte offset in the pixel, word dtype, bit shift, bit count, output dtype).
_FIELDS: dict[str, dict[str, tuple[int, str, int, int, str]]] = {
    LEGACY: {
        "RANGE": (0, "<u4", 0, 20, "u4"),
        "FLAGS": (0, "<u4", 28, 4, "u1"),
        "REFLECTIVITY": (4, "u1", 0, 8, "u1"),
        "SIGNAL": (6, "<u2", 0, 16, "u2"),
        "NEAR_IR": (8, "<u2", 0, 16, "u2"),
    },
    SINGLE: {
        "RANGE": (0, "<u4", 0, 19, "u4"),
        "FLAGS": (0, "<u4", 19, 5, "u1"),
        "REFLECTIVITY": (4, "u1", 0, 8, "u1"),
        "SIGNAL": (6, "<u2", 0, 16, "u2"),
        "NEAR_IR": (8, "<u2", 0, 16, "u2"),
        "WINDOW": (11, "u1", 0, 8, "u1"),
    },
    DUAL: {
        "RANGE": (0, "<u4", 0, 19, "u4"),
        "FLAGS": (0, "<u4", 19, 5, "u1"),
        "REFLECTIVITY": (3, "u1", 0, 8, "u1"),
        "RANGE2": (4, "<u4", 0, 19, "u4"),
        "FLAGS2": (4, "<u4", 19, 5, "u1"),
        "REFLECTIVITY2": (7, "u1", 0, 8, "u1"),
        "SIGNAL": (8, "<u2", 0, 16, "u2"),
        "SIGNAL2": (10, "<u2", 0, 16, "u2"),
        "NEAR_IR": (12, "<u2", 0, 16, "u2"),
        "WINDOW": (15, "u1", 0, 8, "u1"),
    },
}
_PIXEL_SIZE = {LEGACY: 12, SINGLE: 12, DUAL: 16}
# LidarFrame attribute (or `extra` key) each packet field comes from / goes to.
_FRAME_ATTR = {"RANGE": "range_mm", "REFLECTIVITY": "reflectivity", "SIGNAL": "signal", "NEAR_IR": "near_ir"}
_EXTRA_DTYPE = {"RANGE2": np.uint32, "REFLECTIVITY2": np.uint16, "SIGNAL2": np.uint16,
                "FLAGS": np.uint8, "FLAGS2": np.uint8}


@dataclass(frozen=True)
class PacketLayout:
    """Byte layout of one lidar packet: sizes in bytes, H pixels per column, C columns per packet."""

    profile: str
    h: int
    c: int
    header_size: int
    col_header_size: int
    pixel_size: int
    col_footer_size: int
    footer_size: int
    dtype: np.dtype  # structured dtype of a whole packet

    @property
    def col_size(self) -> int:
        return self.col_header_size + self.h * self.pixel_size + self.col_footer_size

    @property
    def size(self) -> int:
        return self.header_size + self.c * self.col_size + self.footer_size

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(_FIELDS[self.profile])


@lru_cache(maxsize=32)
def _layout(profile: str, h: int, c: int, header_type: str) -> PacketLayout:
    if profile not in _FIELDS:
        raise LimrsfError(f"udp profile {profile} is not supported by the numpy packet codec "
                          f"(supported: {', '.join(_FIELDS)}); read it with backend='sdk'")
    if header_type != "STANDARD":
        raise LimrsfError(f"packet header type {header_type} is not supported by the numpy packet codec "
                          "(only STANDARD); read it with backend='sdk'")
    psize = _PIXEL_SIZE[profile]
    words = sorted({(off, wdt) for off, wdt, *_ in _FIELDS[profile].values()})
    pixel = np.dtype({"names": [f"b{off}" for off, _ in words], "formats": [wdt for _, wdt in words],
                      "offsets": [off for off, _ in words], "itemsize": psize})
    if profile == LEGACY:
        hdr, chdr, cftr, ftr = 0, 16, 4, 0
        col = np.dtype({"names": ["timestamp", "measurement_id", "frame_id", "encoder", "px", "status"],
                        "formats": ["<u8", "<u2", "<u2", "<u4", (pixel, (h,)), "<u4"],
                        "offsets": [0, 8, 10, 12, 16, 16 + h * psize],
                        "itemsize": chdr + h * psize + cftr})
        pkt = np.dtype({"names": ["cols"], "formats": [(col, (c,))], "offsets": [0], "itemsize": c * col.itemsize})
    else:
        hdr, chdr, cftr, ftr = 32, 12, 0, 32
        col = np.dtype({"names": ["timestamp", "measurement_id", "status", "px"],
                        "formats": ["<u8", "<u2", "<u2", (pixel, (h,))],
                        "offsets": [0, 8, 10, 12], "itemsize": chdr + h * psize})
        size = hdr + c * col.itemsize + ftr
        pkt = np.dtype({"names": ["packet_type", "frame_id", "ids", "cols", "crc"],
                        "formats": ["<u2", "<u2", "<u8", (col, (c,)), "<u8"],
                        "offsets": [0, 2, 4, hdr, size - 8], "itemsize": size})
    return PacketLayout(profile, h, c, hdr, chdr, psize, cftr, ftr, pkt)


def packet_layout(meta: OusterMeta) -> PacketLayout:
    """The packet layout of `meta`'s lidar profile (LimrsfError if the numpy codec does not support it)."""
    return _layout(meta.udp_profile_lidar, meta.pixels_per_column, meta.columns_per_packet, meta.header_type)


def packet_size(meta: OusterMeta) -> int:
    """Bytes per lidar packet for `meta`."""
    return packet_layout(meta).size


# ---- CRC-64/XZ ---------------------------------------------------------------------------------------------

_CRC_POLY = np.uint64(0xC96C5795D7870F42)  # ECMA-182, reflected


@lru_cache(maxsize=1)
def _crc_table() -> np.ndarray:
    t = np.arange(256, dtype=np.uint64)
    for _ in range(8):
        t = np.where(t & np.uint64(1), (t >> np.uint64(1)) ^ _CRC_POLY, t >> np.uint64(1))
    return t


def crc64_xz_reference(data: bytes) -> int:
    """CRC-64/XZ of one byte string, byte at a time (reference for the vectorised version)."""
    table = _crc_table()
    crc = 0xFFFFFFFFFFFFFFFF
    for b in data:
        crc = int(table[(crc ^ b) & 0xFF]) ^ (crc >> 8)
    return crc ^ 0xFFFFFFFFFFFFFFFF


@lru_cache(maxsize=8)
def _crc_position_tables(length: int) -> tuple[np.ndarray, int]:
    """(length, 256) uint64 contributions of byte value b at position p, and the CRC of `length` zero bytes.

    CRC is affine over GF(2): crc(m) = crc(0...0) ^ XOR_p T[p, m[p]], so whole batches are one gather + reduce.
    """
    table = _crc_table()
    tabs = np.empty((length, 256), dtype=np.uint64)
    t = table.copy()  # a byte at the last position: one table step from a zero register
    eight = np.uint64(8)
    mask = np.uint64(0xFF)
    for p in range(length - 1, -1, -1):
        tabs[p] = t
        t = table[(t & mask).astype(np.intp)] ^ (t >> eight)  # followed by one more zero byte
    zero = crc64_xz_reference(bytes(length))
    return tabs, zero


def crc64_xz(data: np.ndarray) -> np.ndarray:
    """(N,) uint64 CRC-64/XZ of each row of an (N, L) uint8 array (the Ouster lidar packet footer CRC)."""
    data = np.asarray(data, dtype=np.uint8)
    if data.ndim == 1:
        data = data[None, :]
    n, length = data.shape
    if length == 0:
        return np.zeros(n, np.uint64)
    tabs, zero = _crc_position_tables(length)
    out = np.empty(n, dtype=np.uint64)
    pos = np.arange(length)
    step = max(1, (1 << 22) // length)  # about 32 MB of gathered uint64 at a time
    for i in range(0, n, step):
        out[i:i + step] = np.bitwise_xor.reduce(tabs[pos, data[i:i + step]], axis=1)
    return out ^ np.uint64(zero)


# ---- decoding ----------------------------------------------------------------------------------------------

def as_packet_array(packets: np.ndarray | bytes | Iterable[bytes], size: int) -> np.ndarray:
    """An (N, size) uint8 array from an array, one bytes object, or an iterable of bytes; LimrsfError on sizes."""
    if isinstance(packets, np.ndarray):
        arr = packets
        if arr.ndim == 1:
            arr = arr[None, :]
    else:
        if isinstance(packets, (bytes, bytearray, memoryview)):
            packets = [bytes(packets)]
        items = [bytes(p) for p in packets]
        bad = [len(p) for p in items if len(p) != size]
        if bad:
            raise LimrsfError(f"lidar packet of {bad[0]} bytes, the metadata's format needs {size} bytes")
        arr = np.frombuffer(b"".join(items), dtype=np.uint8).reshape(len(items), size)
    if arr.dtype != np.uint8 or arr.ndim != 2:
        raise LimrsfError(f"lidar packets must be an (N, size) uint8 array, got {arr.dtype} {arr.shape}")
    return arr


def _size_message(n: int, meta: OusterMeta, lay: PacketLayout) -> str:
    return (f"lidar packet of {n} bytes, but the metadata ({meta.udp_profile_lidar}, {lay.h} beams, "
            f"{lay.c} columns per packet) needs {lay.size} bytes: metadata from another sensor or profile?")


def decode_packets(packets: np.ndarray | Iterable[bytes], meta: OusterMeta, fields: Iterable[str] | None = None,
                   check_ids: bool = True, check_crc: bool = False) -> dict[str, np.ndarray]:
    """Decode N lidar packets.

    Returns per packet (N,): frame_id, init_id, serial, packet_type, crc (non-legacy); per column (N, C):
    timestamp (uint64 ns), measurement_id, status (uint32; bit 0 = valid); per pixel (N, H, C): RANGE (mm),
    REFLECTIVITY, SIGNAL, NEAR_IR, FLAGS, WINDOW, and RANGE2/REFLECTIVITY2/SIGNAL2/FLAGS2 for DUAL
    (`fields` selects a subset). LEGACY packets carry no init_id or serial; the metadata's are reported.
    Raises LimrsfError (without a path: the caller adds it) for a wrong size or packet type, an init_id or
    serial other than the metadata's (`check_ids`), or, with `check_crc`, a footer CRC-64 mismatch (only
    FW >= 3.0 fills the CRC; older firmware, like the FW 2.2 test capture, leaves it zero).
    """
    lay = packet_layout(meta)
    if not isinstance(packets, np.ndarray):
        if isinstance(packets, (bytes, bytearray, memoryview)):
            packets = [packets]
        packets = [bytes(p) for p in packets]
        for p in packets:
            if len(p) != lay.size:
                raise LimrsfError(_size_message(len(p), meta, lay))
    elif packets.ndim == 2 and packets.shape[1] != lay.size:
        raise LimrsfError(_size_message(packets.shape[1], meta, lay))
    arr = as_packet_array(packets, lay.size)
    n = arr.shape[0]
    pk = np.ascontiguousarray(arr).view(lay.dtype).reshape(n)
    cols = pk["cols"]
    out: dict[str, np.ndarray] = {}
    legacy = lay.profile == LEGACY
    if legacy:
        out["frame_id"] = cols["frame_id"][:, 0].astype(np.uint32)
        out["init_id"] = np.full(n, meta.init_id, np.uint32)
        out["serial"] = np.full(n, int(meta.serial) if meta.serial.isdigit() else 0, np.uint64)
        out["status"] = cols["status"].astype(np.uint32)
        out["encoder_count"] = cols["encoder"].copy()
    else:
        ids = pk["ids"]
        out["packet_type"] = pk["packet_type"].copy()
        out["frame_id"] = pk["frame_id"].astype(np.uint32)
        out["init_id"] = (ids & np.uint64(0xFFFFFF)).astype(np.uint32)
        out["serial"] = ids >> np.uint64(24)
        out["crc"] = pk["crc"].copy()
        out["status"] = cols["status"].astype(np.uint32)
        if n:
            bad_type = out["packet_type"] != 1
            if bad_type.any():
                raise LimrsfError(f"{int(bad_type.sum())} of {n} packets are not lidar packets "
                                  f"(packet_type {int(out['packet_type'][bad_type][0])}, expected 1)")
            if check_ids:
                _check_ids(out["init_id"], meta.init_id, "init_id", n)
                sn = int(meta.serial) if meta.serial.isdigit() else -1
                _check_ids(out["serial"], sn, "serial number", n)
            if check_crc:
                bad = crc64_xz(arr[:, :-8]) != out["crc"]
                if bad.any():
                    raise LimrsfError(f"{int(bad.sum())} of {n} packets fail the CRC-64 check")
    out["timestamp"] = cols["timestamp"].copy()
    out["measurement_id"] = cols["measurement_id"].copy()
    px = cols["px"]  # (N, C, H) structured
    wanted = lay.fields if fields is None else tuple(fields)
    for name in wanted:
        if name not in _FIELDS[lay.profile]:
            continue
        off, _, shift, bits, odt = _FIELDS[lay.profile][name]
        word = px[f"b{off}"].transpose(0, 2, 1)  # (N, H, C) view
        if shift == 0 and bits == 8 * word.dtype.itemsize:
            out[name] = np.array(word, dtype=odt, order="C")
        else:
            mask = (1 << bits) - 1
            if shift:
                v = np.right_shift(word, shift, order="C")
                v &= word.dtype.type(mask)
            else:
                v = np.bitwise_and(word, word.dtype.type(mask), order="C")
            out[name] = v if v.dtype == np.dtype(odt) else v.astype(odt)
    return out


def _check_ids(got: np.ndarray, want: int, what: str, n: int) -> None:
    bad = got != want
    if bad.any():
        raise LimrsfError(f"{int(bad.sum())} of {n} lidar packets have {what} {int(got[bad][0])}, the metadata "
                          f"says {want}: the metadata belongs to another sensor or power-on session")


# ---- encoding ----------------------------------------------------------------------------------------------

def _frame_field(frame: LidarFrame, name: str) -> np.ndarray | None:
    if name in _FRAME_ATTR:
        return np.asarray(getattr(frame, _FRAME_ATTR[name]))
    v = frame.extra.get(name)
    return None if v is None else np.asarray(v)


def encode_frame(frame: LidarFrame, meta: OusterMeta) -> np.ndarray:
    """(n_packets, packet_size) uint8 lidar packets for one staggered frame.

    One packet per C columns; packets whose columns are all invalid are omitted (as the SDK's
    frame_to_packets does), invalid columns inside a packet get status 0 and zero pixel data. Pixel fields
    come from the frame (RANGE, REFLECTIVITY, SIGNAL, NEAR_IR) and `extra` (RANGE2, REFLECTIVITY2, SIGNAL2,
    FLAGS, FLAGS2; zero when absent). Non-legacy packets get the STANDARD header and a CRC-64/XZ footer.
    """
    lay = packet_layout(meta)
    h, w = meta.shape
    c = lay.c
    if frame.range_mm.shape != (h, w):
        raise LimrsfError(f"frame {frame.frame_id} is {frame.range_mm.shape[0]}x{frame.range_mm.shape[1]}, "
                          f"the metadata says {h}x{w} (beams x columns)")
    valid = np.asarray(frame.valid_columns, dtype=bool)
    if valid.shape != (w,) or np.shape(frame.timestamps_ns) != (w,):
        raise LimrsfError(f"frame {frame.frame_id}: valid_columns and timestamps_ns must have {w} entries")
    keep = np.flatnonzero(valid.reshape(-1, c).any(axis=1))  # packet indices
    n = keep.size
    pk = np.zeros(n, dtype=lay.dtype)
    if n == 0:
        return pk.view(np.uint8).reshape(0, lay.size)
    colidx = keep[:, None] * c + np.arange(c)[None, :]  # (n, C) measurement ids
    vmask = valid[colidx]  # (n, C)
    cols = pk["cols"]
    cols["timestamp"] = np.asarray(frame.timestamps_ns).astype(np.uint64)[colidx]
    cols["measurement_id"] = colidx.astype(np.uint16)
    fid = int(frame.frame_id) & 0xFFFF
    if lay.profile == LEGACY:
        cols["frame_id"] = fid
        cols["encoder"] = (colidx * LEGACY_ENCODER_TICKS // w).astype(np.uint32)
        cols["status"] = np.where(vmask, np.uint32(LEGACY_STATUS_VALID), np.uint32(0))
    else:
        pk["packet_type"] = 1
        pk["frame_id"] = fid
        sn = int(meta.serial) if meta.serial.isdigit() else 0
        if not (0 <= meta.init_id < 1 << 24 and 0 <= sn < 1 << 40):
            raise LimrsfError(f"init_id {meta.init_id} or serial {meta.serial} does not fit the packet header")
        pk["ids"] = np.uint64(meta.init_id | (sn << 24))
        cols["status"] = vmask.astype(np.uint16)
    px = cols["px"]  # (n, C, H)
    words: dict[int, np.ndarray] = {}
    word_dtype: dict[int, str] = {}
    for name, (off, wdt, shift, bits, _) in _FIELDS[lay.profile].items():
        src = _frame_field(frame, name)
        if src is None:
            continue
        if src.shape != (h, w):
            raise LimrsfError(f"frame {frame.frame_id}: field {name} has shape {src.shape}, expected {(h, w)}")
        vals = src[:, colidx].transpose(1, 2, 0)  # (n, C, H)
        vals = np.where(vmask[:, :, None], vals, 0)
        limit = (1 << bits) - 1
        if vals.size and (vals.min() < 0 or vals.max() > limit):
            raise LimrsfError(f"frame {frame.frame_id}: {name} values exceed the {lay.profile} profile's "
                              f"{bits}-bit field (0..{limit})")
        part = vals.astype(np.uint64) << np.uint64(shift)
        words[off] = part if off not in words else words[off] | part
        word_dtype[off] = wdt
    for off, val in words.items():
        px[f"b{off}"] = val.astype(word_dtype[off])
    raw = pk.view(np.uint8).reshape(n, lay.size)
    if lay.profile != LEGACY:
        pk["crc"] = packet_crcs(raw, meta)
    return raw


@lru_cache(maxsize=8)
def _sdk_packet_format(meta: OusterMeta):
    """ouster-sdk's PacketFormat for `meta` (its C++ CRC is ~40x faster than ours), or None without the SDK."""
    try:
        from ouster.sdk import core

        from limrsf.drivers.ouster_meta import meta_to_json
    except ImportError:
        return None
    return core.PacketFormat(core.SensorInfo(meta_to_json(meta)))


def packet_crcs(raw: np.ndarray, meta: OusterMeta) -> np.ndarray:
    """(N,) footer CRC-64/XZ of (N, size) packets (over all bytes but the last 8)."""
    pf = _sdk_packet_format(meta)
    if pf is None:
        return crc64_xz(raw[:, :-8])
    return np.fromiter((pf.calculate_crc(row) for row in raw), dtype=np.uint64, count=len(raw))


# ---- assembling frames ----------------------------------------------------------------------------------

@dataclass
class AssemblyStats:
    """What `assemble_frames` saw; read it after (or while) iterating.

    Missing packets of the first frame before its first packet make `partial_start`, those of the last frame
    after its last packet make `partial_end` (a capture started or stopped mid-revolution); every other
    packet missing inside a yielded frame counts in `dropped_packets`. Only packets of the column window count.
    """

    packets: int = 0  # lidar packets consumed
    frames: int = 0  # frames yielded
    complete_frames: int = 0  # every packet of the column window arrived
    partial_start: int = 0  # 1 if the first frame lacked its leading packets
    partial_end: int = 0  # 1 if the last frame lacked its trailing packets
    dropped_packets: int = 0  # packets missing inside yielded frames, not at the capture's start or end
    late_packets: int = 0  # packets of a frame already yielded (out of order), discarded
    skipped_frames: int = 0  # frame ids never seen between two yielded frames

    @property
    def partial_frames(self) -> int:
        return self.partial_start + self.partial_end


class _Builder:
    """The frame being filled: staggered (H, W) images placed by measurement_id."""

    def __init__(self, meta: OusterMeta, frame_id: int, names: tuple[str, ...]) -> None:
        h, w = meta.shape
        self.frame_id = frame_id
        self.fields = {k: np.zeros((h, w), _EXTRA_DTYPE.get(k, np.uint32 if k == "RANGE" else np.uint16))
                       for k in names}
        self.timestamps = np.zeros(w, np.int64)
        self.status = np.zeros(w, np.uint32)
        self.arrived = np.zeros(w, bool)

    def add(self, dec: dict[str, np.ndarray], a: int, b: int, w: int) -> None:
        mids = dec["measurement_id"][a:b].astype(np.intp)  # (n, C)
        if mids.size and int(mids.max()) >= w:
            raise LimrsfError(f"measurement_id {int(mids.max())} is outside the metadata's {w} columns")
        flat = mids.ravel()
        self.arrived[flat] = True
        self.timestamps[flat] = dec["timestamp"][a:b].ravel().astype(np.int64)
        self.status[flat] = dec["status"][a:b].ravel()
        for k, img in self.fields.items():
            v = dec[k][a:b]  # (n, H, C)
            img[:, flat] = v.transpose(1, 0, 2).reshape(v.shape[1], -1)


def _frame_order(meta: OusterMeta) -> tuple[np.ndarray, np.ndarray]:
    """Packet indices in sending order from the window start, and which of them lie in the column window."""
    c = meta.columns_per_packet
    p = meta.columns // c
    order = np.roll(np.arange(p), -(meta.column_window[0] // c))
    in_window = meta.window_columns.reshape(p, c).any(axis=1)[order]
    return order, in_window


def _finish(b: _Builder, meta: OusterMeta, stats: AssemblyStats, first: bool, last: bool) -> LidarFrame:
    c = meta.columns_per_packet
    order, in_window = _frame_order(meta)
    got = b.arrived.reshape(-1, c).any(axis=1)[order]
    missing = in_window & ~got
    if not missing.any():
        stats.complete_frames += 1
    else:
        idx = np.flatnonzero(got)
        lead = missing[: idx[0]].sum() if idx.size else 0
        trail = missing[idx[-1] + 1:].sum() if idx.size else 0
        excused = 0
        if first and lead:
            stats.partial_start = 1
            excused += int(lead)
        if last and trail:
            stats.partial_end = 1
            excused += int(trail)
        stats.dropped_packets += int(missing.sum()) - excused
    valid = b.arrived & ((b.status & 1) != 0)
    if not valid.all():  # as the SDK: a column whose status bit is clear carries no data and no timestamp
        b.timestamps[~valid] = 0
        for img in b.fields.values():
            img[:, ~valid] = 0
    rng = b.fields["RANGE"]
    extra = {k: v for k, v in b.fields.items() if k not in _FRAME_ATTR}
    stats.frames += 1
    return LidarFrame(
        frame_id=b.frame_id,
        timestamps_ns=b.timestamps,
        range_mm=rng,
        reflectivity=b.fields["REFLECTIVITY"],
        signal=b.fields["SIGNAL"],
        near_ir=b.fields["NEAR_IR"],
        valid_columns=valid,
        xyz=ouster_geometry.xyz(meta, rng),
        extra=extra,
    )


def _batches(packet_iter: Iterable[np.ndarray | bytes], batch: int) -> Iterator[np.ndarray | list[bytes]]:
    """Pass (N, size) arrays through; gather single packets into lists of `batch`."""
    pending: list[bytes] = []
    for item in packet_iter:
        if isinstance(item, np.ndarray) and item.ndim == 2:
            if pending:
                yield pending
                pending = []
            yield item
        else:
            pending.append(bytes(item))
            if len(pending) >= batch:
                yield pending
                pending = []
    if pending:
        yield pending


def assemble_frames(packet_iter: Iterable[np.ndarray | bytes], meta: OusterMeta,
                    stats: AssemblyStats | None = None, batch: int = 512,
                    check_ids: bool = True) -> Iterator[LidarFrame]:
    """Group lidar packets (bytes each, or (N, size) uint8 batches) into LidarFrames by frame_id.

    Columns are placed by measurement_id; columns whose packet never arrived, or whose status bit 0 is clear,
    have valid_columns False, zero data and timestamp 0 (as in ouster-sdk frames). xyz comes from ouster_geometry. Counts go into `stats` if given. Packets are decoded in
    batches of about `batch`, so only the per-frame work is Python-level.
    """
    stats = stats if stats is not None else AssemblyStats()
    lay = packet_layout(meta)
    names = tuple(k for k in lay.fields if k in _FRAME_ATTR or k in _EXTRA_DTYPE)
    w = meta.columns
    cur: _Builder | None = None
    first = True
    for arr in _batches(packet_iter, batch):
        dec = decode_packets(arr, meta, fields=names, check_ids=check_ids)
        fid = dec["frame_id"].astype(np.int64)
        n = fid.size
        stats.packets += n
        if n == 0:
            continue
        cuts = np.concatenate([[0], np.flatnonzero(np.diff(fid)) + 1, [n]])
        for a, b in zip(cuts[:-1], cuts[1:]):
            f = int(fid[a])
            if cur is not None and f != cur.frame_id:
                d = (f - cur.frame_id) % 65536
                if d >= 32768:  # behind the frame being filled: a late packet of an earlier frame
                    stats.late_packets += int(b - a)
                    continue
                stats.skipped_frames += d - 1
                yield _finish(cur, meta, stats, first, False)
                first = False
                cur = None
            if cur is None:
                cur = _Builder(meta, f, names)
            cur.add(dec, int(a), int(b), w)
    if cur is not None:
        yield _finish(cur, meta, stats, first, True)
