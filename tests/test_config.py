import pytest

from daemon.config import ConfigError, bundled_config_path, load_config, parse_config


def test_demo_config_is_valid():
    cfg = load_config(bundled_config_path("demo"))
    assert cfg.camera.url.startswith("sim://tensile")
    assert cfg.load.url == "sim://utm"
    assert cfg.tracking.extensometer.point_b[0] - cfg.tracking.extensometer.point_a[0] == 625.0
    assert cfg.uses_simulation


def test_every_problem_is_listed_with_its_key_path():
    bad = {
        "camera": {"url": "sim://tensile", "fsp": 10},
        "tracking": {"extensometer": {"point_a": [1, 2]}, "grid": {"roi": [10, 10, 5, 50]}},
        "recording": {"image_format": "bmp"},
        "colour": "blue",
    }
    with pytest.raises(ConfigError) as info:
        parse_config(bad, source="bad.yaml")
    text = str(info.value)
    assert "bad.yaml: 5 problem(s)" in text
    assert "camera.fsp: unknown key" in text
    assert "tracking.extensometer.point_b: Field required" in text
    assert "tracking.grid.roi:" in text and "max > min" in text
    assert "recording.image_format:" in text
    assert "colour: unknown key" in text


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="does not exist; copy one from configs/"):
        load_config(tmp_path / "nope.yaml")
    p = tmp_path / "broken.yaml"
    p.write_text("camera: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(p)
    p.write_text("- just a list\n")
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_config(p)


def test_identical_extensometer_points_are_refused():
    with pytest.raises(ConfigError, match="same point"):
        parse_config({"camera": {"url": "sim://tensile"},
                      "tracking": {"extensometer": {"point_a": [5, 5], "point_b": [5, 5]}}})


def test_every_shipped_config_is_valid():
    from pathlib import Path

    folder = Path(bundled_config_path("demo")).parent
    configs = sorted(folder.glob("*.yaml"))
    assert len(configs) >= 2
    for path in configs:
        cfg = load_config(path)
        assert cfg.camera.url and cfg.tracking.extensometer is not None, path
