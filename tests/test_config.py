from pathlib import Path

import pytest

from limrsf.config import Config, format_config, load_config
from limrsf.errors import LimrsfError


def test_defaults_are_the_papers_parameters():
    c = Config()
    assert (c.mesh.outlier_k, c.mesh.outlier_std_ratio) == (20, 2.0)
    assert c.mesh.normal_radius_m == 0.5 and c.mesh.poisson_depth == 13
    assert c.mesh.density_threshold == 0.3
    assert (c.mesh.full_vertices, c.mesh.target_vertices) == (150_000, 10_000)
    assert (c.eval.percentile, c.eval.mapping_radius_m) == (60.0, 0.5)
    assert c.lidar.max_range_m == 35.0 and (c.camera.width, c.camera.height) == (1440, 1080)
    assert c.camera.hfov_deg == 70.0
    assert c.sim.room_length_m * c.sim.room_width_m == pytest.approx(120.0)


def test_yaml_toml_and_overrides(tmp_path: Path):
    y = tmp_path / "c.yaml"
    y.write_text("mesh:\n  poisson_depth: 10\neval:\n  percentile: 50\n")
    c = load_config(y, ["mesh.target_vertices=5000"])
    assert c.mesh.poisson_depth == 10 and c.eval.percentile == 50.0 and c.mesh.target_vertices == 5000
    t = tmp_path / "c.toml"
    t.write_text(format_config(c))
    assert load_config(t) == c  # show's output loads back to the same configuration


@pytest.mark.parametrize(
    "text, needle",
    [("mesh:\n  poison_depth: 3\n", "unknown key 'mesh.poison_depth'"), ("meshes: {}\n", "unknown config section"),
     ("mesh:\n  poisson_depth: deep\n", "cannot read 'deep' as int"), ("mesh: [1, 2\n", "not valid YAML")],
)
def test_bad_config_names_file_and_problem(tmp_path: Path, text: str, needle: str):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(LimrsfError) as e:
        load_config(f)
    assert needle in str(e.value) and "bad.yaml" in str(e.value)


def test_bad_override():
    with pytest.raises(LimrsfError, match="expected section.key=value"):
        load_config(None, ["poisson_depth=3"])
