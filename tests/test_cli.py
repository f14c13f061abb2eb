"""The command line contract: every command present with --help, one-line errors with exit code 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from limrsf.cli import build_parser, main

COMMANDS = [
    ["demo"], ["sim", "room"], ["info"], ["scan"], ["record"], ["calib", "board"], ["calib", "intrinsics"],
    ["calib", "extrinsics"], ["colorize"], ["mesh"], ["serve"], ["eval", "blindspots"], ["eval", "images"],
    ["eval", "report"], ["config", "show"],
]


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "limrsf", *args], capture_output=True, text=True, cwd=cwd, timeout=120)


@pytest.mark.parametrize("cmd", COMMANDS, ids=" ".join)
def test_every_contract_command_has_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([*cmd, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: limrsf " + " ".join(cmd)) and len(out.splitlines()) > 3


def test_version_and_top_help():
    r = run("--version")
    assert r.returncode == 0 and r.stdout.startswith("limrsf ")
    r = run("--help")
    assert r.returncode == 0
    for cmd in {c[0] for c in COMMANDS}:
        assert cmd in r.stdout


@pytest.mark.parametrize(
    "args",
    [
        ["info", "/nonexistent/x.pcap"],
        ["scan", "/nonexistent/x.pcap", "--out", "s.ply"],
        ["mesh", "/nonexistent/c.ply", "--out", "m"],
        ["calib", "intrinsics", "/nonexistent/a.png", "--board", "chessboard:9x6:0.08", "--out", "c.yaml"],
        ["eval", "images", "--truth", "/nonexistent/a.png", "--test", "/nonexistent/b.png"],
        ["colorize", "/nonexistent/session", "--camera", "c.yaml", "--extrinsics", "e.yaml", "--out", "o.ply"],
        ["--config", "/nonexistent/cfg.yaml", "config", "show"],
    ],
)
def test_missing_input_is_one_line_and_exit_2(args, tmp_path):
    r = run(*args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "/nonexistent/" in r.stderr and "Traceback" not in r.stderr
    assert not list(tmp_path.iterdir())  # nothing written


def test_usage_errors_are_one_line(tmp_path):
    for args in (["sim", "room"], ["bogus"], ["mesh"], ["--set", "nosuch", "config", "show"]):
        r = run(*args, cwd=tmp_path)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)


def test_a_bad_input_file_is_named_in_one_line(tmp_path):
    cloud = tmp_path / "c.ply"
    cloud.write_bytes(b"ply\n")
    r = run("--quiet", "mesh", str(cloud), "--out", str(tmp_path / "m"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "c.ply" in r.stderr, r.stderr
    assert "not implemented yet" not in r.stderr and "Traceback" not in r.stderr


def test_config_show_reflects_file_and_overrides(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[mesh]\npoisson_depth = 11\n")
    r = run("--config", str(cfg), "--set", "eval.percentile=55", "config", "show")
    assert r.returncode == 0
    assert "poisson_depth = 11" in r.stdout and "percentile = 55.0" in r.stdout and "[lidar]" in r.stdout


def test_sim_room_small_from_the_command_line_is_deterministic(tmp_path, small_session):
    """Same seed as the `small_session` fixture (simulated through the Python API): byte-identical outputs."""
    from limrsf.session import open_session

    seed = str(open_session(small_session).info["seed"])
    r = run("--quiet", "sim", "room", "--small", "--out", str(tmp_path / "s"), "--seed", seed)
    assert r.returncode == 0, r.stderr
    assert "LiDAR frames" in r.stdout and (tmp_path / "s" / "session.yaml").is_file()
    assert r.stderr == ""  # --quiet: no progress lines
    for rel in ("lidar.pcap", "camera/000001.png", "calib/charuco/000002.png", "calib/lidar.pcap", "gt/trajectory.tum"):
        assert (tmp_path / "s" / rel).read_bytes() == (small_session / rel).read_bytes(), rel


def test_parser_is_buildable_without_side_effects():
    assert build_parser().prog == "limrsf"


# ---- the parser's structure: stages, configuration options, logging, several paths ------------------------------


def _effective(*argv: str):
    from limrsf.cli import effective_config

    return effective_config(build_parser().parse_args(list(argv)))


def test_options_with_a_configuration_home_default_to_it_and_set_it(tmp_path):
    """record's port, mode, profile and timeouts, serve's host/port/protocol/topic, mesh and eval parameters:
    the configuration's value unless the option is given, and then the configuration the stage reads."""
    rec = ["record", "--lidar", "h", "--camera", "c", "--out", str(tmp_path / "r")]
    cfg = _effective("--set", "lidar.udp_port=7600", "--set", "record.trigger=Line0", *rec)
    assert (cfg.lidar.udp_port, cfg.record.trigger, cfg.lidar.columns) == (7600, "Line0", 1024)
    cfg = _effective("--set", "lidar.udp_port=7600", *rec, "--lidar-port", "7700", "--lidar-mode", "2048x10",
                     "--udp-profile", "LEGACY", "--lidar-timeout", "5", "--pixel-format", "Mono8")
    assert (cfg.lidar.udp_port, cfg.lidar.columns, cfg.lidar.rate_hz, cfg.lidar.udp_profile) == (7700, 2048, 10, "LEGACY")
    assert (cfg.record.lidar_timeout_s, cfg.record.pixel_format) == (5.0, "Mono8")
    mesh = tmp_path / "m.ply"
    mesh.write_text("x")
    cfg = _effective("serve", str(mesh), "--port", "10001", "--protocol", "ros2")
    assert (cfg.serve.host, cfg.serve.port, cfg.serve.protocol, cfg.serve.topic) == ("127.0.0.1", 10001, "ros2", "/limrsf/mesh")
    cfg = _effective("eval", "blindspots", "--cloud", str(mesh), "--mesh", str(mesh), "--percentile", "55")
    assert (cfg.eval.percentile, cfg.eval.mapping_radius_m) == (55.0, 0.5)
    assert _effective("mesh", str(mesh), "--out", str(tmp_path / "o"), "--target-vertices", "5000").mesh.target_vertices == 5000


def test_a_bad_option_value_is_a_one_line_error_before_any_device_is_opened(tmp_path, capsys):
    for bad in (["--lidar-mode", "1024x15"], ["--lidar-mode", "fast"]):  # not an Ouster mode; not a mode at all
        capsys.readouterr()
        try:
            rc = main(["record", "--lidar", "127.0.0.1", "--camera", "NoSuchCamera", "--out", str(tmp_path / "r"), *bad])
        except SystemExit as e:  # argparse's own usage error
            rc = e.code
        assert rc == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--lidar-mode" in err and "NoSuchCamera" not in err, err
    assert not (tmp_path / "r").exists()


def test_library_warnings_print_on_stderr_and_quiet_drops_only_progress(monkeypatch, tmp_path, capsys):
    import logging

    from limrsf.commands import config as config_command

    def show(args, cfg):
        logging.getLogger("limrsf.drivers.ouster_live").warning("socket buffer 208 kB,\n not the 8 MiB asked")
        logging.getLogger("limrsf.fusion").info("map 40% done")
        print("shown")
        return 0

    monkeypatch.setattr(config_command, "run_show", show)
    for quiet in (False, True):
        capsys.readouterr()
        assert main(["--quiet"] * quiet + ["config", "show"]) == 0
        out, err = capsys.readouterr()
        assert out == "shown\n"
        lines = err.splitlines()
        assert lines[0] == "limrsf: warning: socket buffer 208 kB, not the 8 MiB asked"
        assert lines[1:] == ([] if quiet else ["limrsf: map 40% done"])


def test_info_takes_several_paths(ouster_real, tmp_path, capsys):
    """`limrsf info *.pcap`: one block per path; --json a list of the descriptions (one path: the description)."""
    import json

    pcap = ouster_real / "OS-0-32-U1_v2.2.0_1024x10.pcap"
    ply = tmp_path / "a.ply"
    ply.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nend_header\n")
    capsys.readouterr()
    assert main(["info", str(pcap), str(ply), "--json", str(tmp_path / "i.json")]) == 0
    out = capsys.readouterr().out
    blocks = out.split("\n\n")
    assert len(blocks) == 2 and blocks[0].startswith("kind: pcap") and blocks[1].startswith("kind: ply")
    both = json.loads((tmp_path / "i.json").read_text())
    assert [d["kind"] for d in both] == ["pcap", "ply"] and both[1]["points"] == 0
    assert main(["info", str(ply), "--json", str(tmp_path / "one.json")]) == 0
    assert json.loads((tmp_path / "one.json").read_text()) == both[1]
    assert main(["info", str(pcap), str(ply), "--meta", str(pcap.with_suffix(".json"))]) == 2
    assert "--meta" in capsys.readouterr().err
