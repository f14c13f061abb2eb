"""Ouster driver: metadata, geometry, packet codec, pcap I/O and the two readers, checked against ouster-sdk 1.0.1.

Real-data tests use the OS0-32 capture from the Ouster SDK's test data (BSD-3) in shared/data/ouster-real and
are skipped when it is absent; the synthetic round trips need only the package's own intrinsics file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from limrsf.drivers import ouster, ouster_geometry, ouster_packets, pcap_io
from limrsf.drivers.ouster_meta import OusterMeta, load_meta, meta_to_json, os0_32_meta, parse_meta, write_meta
from limrsf.drivers.ouster_packets import AssemblyStats
from limrsf.errors import LimrsfError
from limrsf.frames import LidarFrame

core = pytest.importorskip("ouster.sdk.core")
sdk_pcap = pytest.importorskip("ouster.sdk.pcap")

REAL_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ouster-real"
REAL_PCAP = REAL_DIR / "OS-0-32-U1_v2.2.0_1024x10.pcap"
REAL_JSON = REAL_DIR / "OS-0-32-U1_v2.2.0_1024x10.json"
REAL_DIGEST = REAL_DIR / "OS-0-32-U1_v2.2.0_1024x10_digest.json"
PROFILES = ["RNG19_RFL8_SIG16_NIR16", "RNG19_RFL8_SIG16_NIR16_DUAL", "LEGACY"]

needs_real = pytest.mark.skipif(not REAL_PCAP.is_file() or not REAL_JSON.is_file(),
                                reason=f"real Ouster capture not found in {REAL_DIR}")


def _md5(a: np.ndarray) -> str:
    return hashlib.md5(np.ascontiguousarray(a).tobytes()).hexdigest()


def synthetic_frame(meta: OusterMeta, frame_id: int, rng: np.random.Generator, t0_ns: int) -> LidarFrame:
    """Random staggered frame: full-width ranges, 10 % no return, scattered invalid columns, one dropped packet."""
    h, w = meta.shape
    bits = 20 if meta.udp_profile_lidar == "LEGACY" else 19
    valid = np.ones(w, bool)
    valid[rng.choice(w, 40, replace=False)] = False
    valid[48:64] = False  # a whole packet of invalid columns: the encoder omits it
    col = valid[None, :]
    rng_mm = np.where(col, rng.integers(0, 1 << bits, (h, w)), 0).astype(np.uint32)
    rng_mm[rng.random((h, w)) < 0.1] = 0

    def u16(hi: int) -> np.ndarray:
        return np.where(col, rng.integers(0, hi, (h, w)), 0).astype(np.uint16)

    ts = (t0_ns + np.arange(w) * (1e9 / meta.rate_hz / w)).astype(np.int64) + rng.integers(0, 999, w)
    extra = {}
    if meta.udp_profile_lidar.endswith("DUAL"):
        extra = {"RANGE2": np.where(col, rng.integers(0, 1 << 19, (h, w)), 0).astype(np.uint32),
                 "REFLECTIVITY2": u16(256), "SIGNAL2": u16(1 << 16)}
    return LidarFrame(frame_id, ts, rng_mm, u16(256), u16(1 << 16), u16(1 << 16), valid,
                      ouster_geometry.xyz(meta, rng_mm), extra)


def sdk_info(meta: OusterMeta):
    return core.SensorInfo(meta_to_json(meta))


# ---- real capture ------------------------------------------------------------------------------------------

@needs_real
def test_real_capture_sdk_and_numpy_readers_agree():
    a = list(ouster.read_frames(REAL_PCAP, backend="sdk"))
    stats = AssemblyStats()
    b = list(ouster.read_frames(REAL_PCAP, backend="numpy", stats=stats))
    assert len(a) == len(b) == 1
    fa, fb = a[0], b[0]
    assert fa.frame_id == fb.frame_id == 1453
    assert fa.range_mm.shape == (32, 1024)
    assert stats.packets == 64 and stats.complete_frames == 1 and stats.dropped_packets == 0
    for name in ("range_mm", "reflectivity", "signal", "near_ir", "timestamps_ns", "valid_columns"):
        assert np.array_equal(getattr(fa, name), getattr(fb, name)), name
    assert set(fa.extra) == set(fb.extra) == {"RANGE2", "REFLECTIVITY2", "SIGNAL2", "FLAGS", "FLAGS2"}
    for k in fa.extra:
        assert np.array_equal(fa.extra[k], fb.extra[k]), k
    assert fb.valid_columns.all() and (fb.range_mm > 0).mean() > 0.5 and (fb.extra["RANGE2"] > 0).any()
    assert np.abs(fa.xyz - fb.xyz).max() < 1e-6
    assert np.all(fb.xyz[fb.range_mm == 0] == 0)


@needs_real
def test_real_xyz_lut_equals_sdk_xyzlut():
    meta = load_meta(REAL_JSON)
    info = core.SensorInfo(REAL_JSON.read_text())
    lut = core.XYZLut(info)
    d, o = ouster_geometry.xyz_lut(meta)
    # the SDK's direction is per millimetre of range, ours per metre; offsets are metres in both
    assert np.abs(np.asarray(lut.direction).reshape(32, 1024, 3) * 1000.0 - d).max() < 1e-9
    assert np.abs(np.asarray(lut.offset).reshape(32, 1024, 3) - o).max() < 1e-9
    rng_mm = np.random.default_rng(0).integers(0, 1 << 19, (32, 1024)).astype(np.uint32)
    rng_mm[::3, ::5] = 0
    assert np.abs(lut(rng_mm) - ouster_geometry.xyz(meta, rng_mm)).max() < 1e-9


@needs_real
@pytest.mark.skipif(not REAL_DIGEST.is_file(), reason="digest file absent")
def test_real_capture_matches_ouster_md5_digests():
    """The digest file is the SDK's StreamDigest: md5 of each field per packet (concatenated) and per scan."""
    digest = json.loads(REAL_DIGEST.read_text())
    meta = load_meta(REAL_JSON)
    payloads = [p for _, port, p in pcap_io.read_udp(REAL_PCAP) if port == meta.udp_port_lidar]
    arr = np.frombuffer(b"".join(payloads), np.uint8).reshape(len(payloads), -1)
    dec = ouster_packets.decode_packets(arr, meta)
    ph = digest["packet_hash"]
    for k in ("RANGE", "RANGE2", "SIGNAL", "SIGNAL2", "REFLECTIVITY", "REFLECTIVITY2", "NEAR_IR", "FLAGS", "FLAGS2"):
        assert _md5(dec[k]) == ph[k], k  # (N, H, 16) in the SDK's dtypes == packets' (H, 16) blocks in order
    assert _md5(dec["timestamp"].astype(np.uint64)) == ph["TIMESTAMP"]
    assert _md5(dec["measurement_id"].astype(np.uint16)) == ph["MEASUREMENT_ID"]
    assert _md5(dec["status"].astype(np.uint32)) == ph["STATUS"]
    # raw 32-bit pixel words straight from the byte layout: header 32 B, column header 12 B, 16 B pixels
    lay = ouster_packets.packet_layout(meta)
    cols = arr[:, 32: 32 + 16 * lay.col_size].reshape(len(arr), 16, lay.col_size)[:, :, 12:]
    words = np.ascontiguousarray(cols).view("<u4").reshape(len(arr), 16, 32, 4).transpose(0, 2, 1, 3)
    for i in range(4):
        assert _md5(words[..., i]) == ph[f"RAW32_WORD{i + 1}"]
    # (ENCODER_COUNT is deprecated and skipped by the SDK's own check; the old SDK hashed zeros as FRAME_ID.)
    scan = digest["scans"][0]
    (f,) = ouster.read_frames(REAL_PCAP, backend="numpy")
    assert str(f.frame_id) == scan["FRAME_ID"]
    assert _md5(f.range_mm) == scan["RANGE"] and _md5(f.extra["RANGE2"]) == scan["RANGE2"]
    assert _md5(f.signal) == scan["SIGNAL"] and _md5(f.extra["SIGNAL2"]) == scan["SIGNAL2"]
    assert _md5(f.reflectivity.astype(np.uint8)) == scan["REFLECTIVITY"]
    assert _md5(f.extra["REFLECTIVITY2"].astype(np.uint8)) == scan["REFLECTIVITY2"]
    assert _md5(f.near_ir) == scan["NEAR_IR"]
    assert _md5(f.timestamps_ns.astype(np.uint64)) == scan["TIMESTAMP"]
    status = np.zeros(meta.columns, np.uint64)
    status[dec["measurement_id"].ravel()] = dec["status"].ravel()
    assert _md5(status) == scan["STATUS"]
    assert _md5(np.arange(meta.columns, dtype=np.uint16)) == scan["MEASUREMENT_ID"]


@needs_real
def test_real_pcap_structure_and_reader():
    """The real capture: microsecond pcap, unfragmented 8448-byte lidar datagrams plus 48-byte IMU ones."""
    recs = list(pcap_io.read_udp(REAL_PCAP))
    assert {(port, len(p)) for _, port, p in recs} == {(7502, 8448), (7503, 48)}
    info = core.SensorInfo(REAL_JSON.read_text())
    src = sdk_pcap.PcapPacketSource(str(REAL_PCAP), sensor_info=[info])
    sdk = [(p.host_timestamp, bytes(np.asarray(p.buf))) for _, p in src if isinstance(p, core.LidarPacket)]
    assert sdk == [(t, p) for t, port, p in recs if port == 7502]


# ---- metadata ----------------------------------------------------------------------------------------------

@needs_real
def test_legacy_and_nested_metadata_agree_and_sim_meta_uses_real_intrinsics():
    legacy = load_meta(REAL_JSON)
    assert (legacy.prod_line, legacy.serial, legacy.init_id) == ("OS-0-32-U1", "992137000142", 9599938)
    assert (legacy.lidar_mode, legacy.columns, legacy.rate_hz, legacy.pixels_per_column) == ("1024x10", 1024, 10, 32)
    assert legacy.udp_profile_lidar == "RNG19_RFL8_SIG16_NIR16_DUAL" and legacy.beam_to_lidar_transform is None
    nested = parse_meta(core.SensorInfo(REAL_JSON.read_text()).to_json_string())  # the SDK's current layout
    assert dataclasses.replace(nested, beam_to_lidar_transform=None) == legacy
    assert np.allclose(nested.beam_to_lidar, legacy.beam_to_lidar)  # the SDK synthesises it from 27.67 mm
    raw = json.loads(REAL_JSON.read_text())
    sim = os0_32_meta()
    assert sim.beam_altitude_deg == tuple(raw["beam_altitude_angles"])
    assert sim.beam_azimuth_deg == tuple(raw["beam_azimuth_angles"])
    assert sim.pixel_shift_by_row == tuple(raw["data_format"]["pixel_shift_by_row"])
    assert sim.lidar_origin_to_beam_origin_mm == raw["lidar_origin_to_beam_origin_mm"]
    assert np.array_equal(sim.lidar_to_sensor.ravel(), raw["lidar_to_sensor_transform"])


@pytest.mark.parametrize("mode", [(512, 10), (1024, 20), (2048, 10)])
@pytest.mark.parametrize("profile", PROFILES)
def test_meta_to_json_is_read_by_sdk(tmp_path, mode, profile):
    meta = os0_32_meta(*mode, udp_profile=profile)
    path = tmp_path / "m.json"
    write_meta(path, meta)
    info = core.SensorInfo(path.read_text())
    assert np.allclose(info.beam_altitude_angles, meta.beam_altitude_deg)
    assert np.allclose(info.beam_azimuth_angles, meta.beam_azimuth_deg)
    assert str(info.config.lidar_mode) == meta.lidar_mode == f"{mode[0]}x{mode[1]}"
    assert (info.w, info.h, info.format.fps) == (mode[0], 32, mode[1])
    assert str(info.format.udp_profile_lidar) == profile
    assert (info.init_id, str(info.sn)) == (meta.init_id, meta.serial)
    assert list(info.format.pixel_shift_by_row) == list(meta.pixel_shift_by_row)
    assert core.PacketFormat(info).lidar_packet_size == ouster_packets.packet_size(meta)
    assert load_meta(path) == meta


def test_bad_metadata_is_a_limrsf_error_naming_the_file(tmp_path):
    cases = {"not_ouster.json": '{"hello": 1}', "invalid.json": '{"beam_altitude_angles": [1, 2',
             "list.json": "[1, 2, 3]",
             "short.json": json.dumps({"beam_altitude_angles": [1.0, 2.0], "beam_azimuth_angles": [0.0],
                                       "lidar_origin_to_beam_origin_mm": 1.0, "lidar_mode": "1024x10"})}
    for name, text in cases.items():
        p = tmp_path / name
        p.write_text(text)
        with pytest.raises(LimrsfError) as exc:
            load_meta(p)
        assert name in str(exc.value)
    with pytest.raises(LimrsfError, match="not Ouster sensor metadata: lacks 'beam_altitude_angles'"):
        load_meta(tmp_path / "not_ouster.json")
    with pytest.raises(LimrsfError, match="not valid JSON"):
        load_meta(tmp_path / "invalid.json")


# ---- geometry ----------------------------------------------------------------------------------------------

def test_destagger_and_stagger_equal_sdk():
    rng = np.random.default_rng(1)
    for meta in (os0_32_meta(1024, 10), os0_32_meta(2048, 10), os0_32_meta(512, 20)):
        info = sdk_info(meta)
        img = rng.integers(0, 1 << 16, meta.shape).astype(np.uint16)
        assert np.array_equal(ouster_geometry.destagger(meta, img), core.destagger(info, img))
        assert np.array_equal(ouster_geometry.stagger(meta, img), core.destagger(info, img, inverse=True))
        img3 = rng.random(meta.shape + (3,))
        assert np.array_equal(ouster_geometry.destagger(meta, img3), core.destagger(info, img3))
        assert np.array_equal(ouster_geometry.stagger(meta, ouster_geometry.destagger(meta, img3)), img3)


def test_xyz_beam_origins_and_sdk_lut_for_beam_to_lidar_with_z():
    meta = os0_32_meta(1024, 10)
    # a beam_to_lidar with a z term exercises the full formula (n = hypot(x, z))
    meta_z = dataclasses.replace(meta, beam_to_lidar_transform=((1.0, 0, 0, 15.8), (0, 1.0, 0, 0),
                                                                (0, 0, 1.0, 7.5), (0, 0, 0, 1.0)))
    rng_mm = np.random.default_rng(2).integers(0, 200_000, meta.shape).astype(np.uint32)
    rng_mm[rng_mm < 20_000] = 0
    for m in (meta, meta_z):
        ours = ouster_geometry.xyz(m, rng_mm)
        assert np.abs(core.XYZLut(sdk_info(m))(rng_mm) - ours).max() < 1e-9
        assert np.all(ours[rng_mm == 0] == 0)
        d, _ = ouster_geometry.xyz_lut(m)
        assert np.allclose(np.linalg.norm(d, axis=-1), 1.0)
        n_m = ouster_geometry.beam_origin_offset_m(m)
        origins = ouster_geometry.beam_origins(m)
        ok = rng_mm > 0
        # a ray caster starting at the beam origin: hit distance + n == range
        dist = np.linalg.norm(ours - origins, axis=-1)
        assert np.allclose(dist[ok], rng_mm[ok] / 1000.0 - n_m, atol=1e-9)
        _, off = ouster_geometry.xyz_lut(m)
        assert np.allclose(origins, off + d * n_m, atol=1e-12)


# ---- packets and round trips -------------------------------------------------------------------------------

@pytest.mark.parametrize("profile", PROFILES)
def test_round_trip_through_sdk_and_numpy(tmp_path, profile):
    meta = os0_32_meta(1024, 10, udp_profile=profile)
    rng = np.random.default_rng(7)
    frames = [synthetic_frame(meta, 65534 + i, rng, 10**12 + i * 10**8) for i in range(3)]  # frame ids wrap
    n = ouster.write_frames(tmp_path / "rt.pcap", tmp_path / "rt.json", frames, meta)
    assert n == 3 * (meta.packets_per_frame - 1)  # the all-invalid packet of each frame is omitted
    sdk = list(ouster.read_frames(tmp_path / "rt.pcap", backend="sdk"))
    stats = AssemblyStats()
    ours = list(ouster.read_frames(tmp_path / "rt.pcap", backend="numpy", stats=stats))
    assert len(sdk) == len(ours) == 3
    assert stats.packets == n and stats.dropped_packets == 3 and stats.complete_frames == 0
    for src, back in (("sdk", sdk), ("numpy", ours)):
        for a, b in zip(frames, back):
            assert b.frame_id == a.frame_id % 65536, src
            for name in ("range_mm", "reflectivity", "signal", "near_ir", "valid_columns"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), (src, name)
            ok = a.valid_columns
            assert np.array_equal(a.timestamps_ns[ok], b.timestamps_ns[ok]), src
            assert np.all(b.timestamps_ns[~ok] == 0), src  # invalid columns carry no timestamp (SDK too)
            for k, v in a.extra.items():
                assert np.array_equal(v, b.extra[k]), (src, k)
            assert np.abs(a.xyz - b.xyz).max() < 1e-9
    for a, b in zip(sdk, ours):  # both readers: identical frames, extra fields included
        assert np.array_equal(a.timestamps_ns, b.timestamps_ns)
        assert set(a.extra) == set(b.extra) and all(np.array_equal(a.extra[k], b.extra[k]) for k in a.extra)
    # the packets themselves: CRC equals the SDK's, and pcap stamps are the packets' last column times
    recs = list(pcap_io.read_udp(tmp_path / "rt.pcap"))
    pk = np.frombuffer(b"".join(p for _, _, p in recs), np.uint8).reshape(len(recs), -1)
    assert np.array_equal([t for t, _, _ in recs], ouster.packet_stamps(pk, meta))
    if profile != "LEGACY":
        pf = core.PacketFormat(sdk_info(meta))
        for row in pk[:: 37]:
            p = core.LidarPacket(pf)
            p.buf[:] = row
            assert pf.crc(p.buf) == pf.calculate_crc(p.buf) == int(ouster_packets.crc64_xz(row[None, :-8])[0])
        assert ouster_packets.decode_packets(pk, meta, check_crc=True)["crc"].all()


def test_sdk_frame_to_packets_decodes_with_numpy():
    """Packets made by the SDK's own encoder decode to the same fields with ours."""
    meta = os0_32_meta(1024, 10, udp_profile="RNG19_RFL8_SIG16_NIR16_DUAL")
    info = sdk_info(meta)
    rng = np.random.default_rng(5)
    f = core.LidarFrame(info)
    for name in ("RANGE", "RANGE2"):
        f.field(name)[:] = rng.integers(0, 1 << 19, meta.shape)
    for name in ("SIGNAL", "SIGNAL2", "NEAR_IR"):
        f.field(name)[:] = rng.integers(0, 1 << 16, meta.shape)
    for name in ("REFLECTIVITY", "REFLECTIVITY2"):
        f.field(name)[:] = rng.integers(0, 256, meta.shape)
    f.timestamp[:] = 10**9 + np.arange(meta.columns) * 97_656
    f.measurement_id[:] = np.arange(meta.columns)
    f.status[:] = 1
    f.frame_id = 42
    pkts = core.frame_to_packets(f, core.PacketFormat(info), info.init_id, info.sn)
    arr = np.stack([np.asarray(p.buf) for p in pkts])
    frames = list(ouster_packets.assemble_frames([arr], meta))
    assert len(frames) == 1 and frames[0].frame_id == 42 and frames[0].valid_columns.all()
    g = frames[0]
    assert np.array_equal(g.range_mm, f.field("RANGE")) and np.array_equal(g.extra["RANGE2"], f.field("RANGE2"))
    assert np.array_equal(g.reflectivity, f.field("REFLECTIVITY")) and np.array_equal(g.near_ir, f.field("NEAR_IR"))
    assert np.array_equal(g.timestamps_ns, f.timestamp.astype(np.int64))
    # and our encoder makes the very same bytes as the SDK's (CRC included)
    ours = ouster_packets.encode_frame(g, meta)
    assert np.array_equal(ours, arr)


def test_missing_packets_are_counted_and_readers_agree(tmp_path):
    meta = os0_32_meta(1024, 10)
    rng = np.random.default_rng(11)
    frames = [synthetic_frame(meta, 10 + i, rng, 10**12 + i * 10**8) for i in range(4)]
    pk = [ouster_packets.encode_frame(f, meta) for f in frames]  # 63 packets each (packet 3 is all-invalid)
    pk[0] = pk[0][5:]  # capture starts mid-revolution: 5 packets missing at the start
    pk[1] = np.delete(pk[1], [10, 11], axis=0)  # 2 dropped inside a frame
    pk[3] = pk[3][:-4]  # capture stops early: 4 missing at the end
    late = pk[1][:1]  # a packet of frame 11 arriving after frame 12 began
    stream = np.concatenate([pk[0], pk[1], pk[2][:20], late, pk[2][20:], pk[3]])
    pcap_io.write_pcap(tmp_path / "d.pcap", stream, ouster.packet_stamps(stream, meta))
    write_meta(tmp_path / "d.json", meta)
    stats = AssemblyStats()
    ours = list(ouster.read_frames(tmp_path / "d.pcap", backend="numpy", stats=stats))
    assert [f.frame_id for f in ours] == [10, 11, 12, 13]
    assert (stats.partial_start, stats.partial_end, stats.late_packets) == (1, 1, 1)
    # the all-invalid packet 3 of frames 11-13 (frame 10's lies in its missing start), plus packets 11, 12
    assert stats.dropped_packets == 3 + 2
    assert stats.packets == len(stream) and stats.complete_frames == 0
    assert not ours[0].valid_columns[:6 * 16].any() and ours[0].valid_columns[6 * 16:].mean() > 0.9
    assert not ours[1].valid_columns[11 * 16: 13 * 16].any()
    assert not ours[3].valid_columns[-4 * 16:].any()
    assert np.all(ours[1].range_mm[:, 11 * 16: 13 * 16] == 0)
    sdk = list(ouster.read_frames(tmp_path / "d.pcap", backend="sdk"))
    assert [f.frame_id for f in sdk] == [10, 11, 12, 13]
    for a, b in zip(sdk, ours):
        assert np.array_equal(a.valid_columns, b.valid_columns)
        assert np.array_equal(a.range_mm, b.range_mm)
        assert np.array_equal(a.timestamps_ns, b.timestamps_ns)


def test_fragmented_and_microsecond_pcaps(tmp_path):
    meta = os0_32_meta(512, 10, udp_profile="RNG19_RFL8_SIG16_NIR16_DUAL")
    rng = np.random.default_rng(3)
    frames = [synthetic_frame(meta, 5, rng, 10**12)]
    ouster.write_frames(tmp_path / "frag.pcap", tmp_path / "frag.json", frames, meta, mtu=1500)
    recs = list(pcap_io.read_udp(tmp_path / "frag.pcap"))
    assert pcap_io.count_records(tmp_path / "frag.pcap") == 6 * len(recs)  # 8456-byte datagrams, 1480 a piece
    for backend in ("sdk", "numpy"):
        (f,) = ouster.read_frames(tmp_path / "frag.pcap", backend=backend)
        assert np.array_equal(f.range_mm, frames[0].range_mm) and np.array_equal(f.signal, frames[0].signal)
    # microsecond-resolution pcap, both readers; stamps keep their microseconds
    payloads = np.stack([np.frombuffer(p, np.uint8) for _, _, p in recs])
    stamps = np.array([t for t, _, _ in recs])
    pcap_io.write_pcap(tmp_path / "us.pcap", payloads, stamps, nanosecond=False)
    back = list(pcap_io.read_udp(tmp_path / "us.pcap"))
    assert [p for _, _, p in back] == [p for _, _, p in recs]
    assert [t for t, _, _ in back] == list(stamps // 1000 * 1000)
    write_meta(tmp_path / "us.json", meta)
    (g,) = ouster.read_frames(tmp_path / "us.pcap", backend="sdk")
    assert np.array_equal(g.range_mm, frames[0].range_mm)
    # a pcap written by the SDK's own pcap.record reads back byte for byte
    pf = core.PacketFormat(sdk_info(meta))
    pkts = []
    for t, row in zip(stamps, payloads):
        p = core.LidarPacket(pf)
        p.buf[:] = row
        p.host_timestamp = int(t)
        pkts.append(p)
    sdk_pcap.record(pkts, str(tmp_path / "sdk.pcap"))
    sdk_back = list(pcap_io.read_udp(tmp_path / "sdk.pcap"))
    assert [p for _, _, p in sdk_back] == [p for _, _, p in recs]
    sdk_stamps = np.array([t for t, _, _ in sdk_back])
    assert np.all(sdk_stamps % 1000 == 0) and np.abs(sdk_stamps - stamps).max() <= 500  # record() rounds to us


# ---- bad input -----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    d = tmp_path_factory.mktemp("cap")
    meta = os0_32_meta(1024, 10)
    rng = np.random.default_rng(9)
    frames = [synthetic_frame(meta, i, rng, 10**12 + i * 10**8) for i in range(2)]
    ouster.write_frames(d / "good.pcap", d / "good.json", frames, meta)
    return d, meta


@pytest.mark.parametrize("backend", ["sdk", "numpy"])
def test_bad_captures_raise_limrsf_error_naming_the_file(capture, backend):
    d, meta = capture
    data = (d / "good.pcap").read_bytes()
    (d / "trunc.pcap").write_bytes(data[: len(data) * 3 // 4])
    (d / "empty.pcap").write_bytes(data[:24])
    (d / "text.pcap").write_text("certainly not a pcap\n" * 4)
    (d / "zero.pcap").write_bytes(b"")
    write_meta(d / "other_init.json", dataclasses.replace(meta, init_id=meta.init_id + 1))
    write_meta(d / "other_serial.json", dataclasses.replace(meta, serial="992100000777"))
    m16 = dataclasses.replace(meta, pixels_per_column=16, beam_altitude_deg=meta.beam_altitude_deg[:16],
                              beam_azimuth_deg=meta.beam_azimuth_deg[:16],
                              pixel_shift_by_row=meta.pixel_shift_by_row[:16])
    write_meta(d / "beams16.json", m16)
    (d / "not_ouster.json").write_text('{"sensor": "velodyne"}')
    cases = [
        ("trunc.pcap", "good.json", "trunc.pcap", "truncated pcap"),
        ("empty.pcap", "good.json", "empty.pcap", "empty pcap: no packets"),
        ("text.pcap", "good.json", "text.pcap", "not a pcap file"),
        ("zero.pcap", "good.json", "zero.pcap", "not a pcap file"),
        ("good.pcap", "not_ouster.json", "not_ouster.json", "not Ouster sensor metadata"),
        ("good.pcap", "other_init.json", "good.pcap", "init_id"),
        ("good.pcap", "other_serial.json", "good.pcap", "serial"),
        ("good.pcap", "beams16.json", "good.pcap", "size|bytes"),
        ("missing.pcap", "good.json", "missing.pcap", "no such"),
        ("good.pcap", "missing.json", "missing.json", "no such"),
    ]
    for pcap_name, meta_name, named, pattern in cases:
        seen = []
        with pytest.raises(LimrsfError, match=pattern) as exc:
            for f in ouster.read_frames(d / pcap_name, d / meta_name, backend=backend):
                seen.append(f.frame_id)
        assert named in str(exc.value), (pcap_name, meta_name, str(exc.value))
        assert str(d / named) == exc.value.path
        if pcap_name == "trunc.pcap":
            assert seen == [0, 1]  # the frames before the damage (the last one partial) come first


def test_default_metadata_path_and_packet_level_errors(capture, tmp_path):
    d, meta = capture
    assert ouster.open_meta_for(d / "good.pcap") == meta
    (tmp_path / "lonely.pcap").write_bytes((d / "good.pcap").read_bytes())
    with pytest.raises(LimrsfError, match="no such Ouster metadata file") as exc:
        ouster.open_meta_for(tmp_path / "lonely.pcap")
    assert "lonely.json" in str(exc.value)
    good = ouster_packets.encode_frame(synthetic_frame(meta, 1, np.random.default_rng(0), 0), meta)
    with pytest.raises(LimrsfError, match="6400 bytes.*8448"):
        ouster_packets.decode_packets(good, dataclasses.replace(meta, udp_profile_lidar="RNG19_RFL8_SIG16_NIR16_DUAL"))
    with pytest.raises(LimrsfError, match="init_id"):
        ouster_packets.decode_packets(good, dataclasses.replace(meta, init_id=1))
    with pytest.raises(LimrsfError, match="CRC"):
        bad = good.copy()
        bad[:, 100] ^= 0xFF
        ouster_packets.decode_packets(bad, meta, check_crc=True)
    with pytest.raises(LimrsfError, match="19-bit"):
        f = synthetic_frame(meta, 1, np.random.default_rng(0), 0)
        f.range_mm[0, 0] = 1 << 19
        ouster_packets.encode_frame(f, meta)
