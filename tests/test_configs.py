"""The shipped configs: default.toml documents every key with its current default; presets validate."""
import pytest

from pipeline import config


def test_default_toml_is_the_documented_reference():
    text = (config.CONFIG_DIR / "default.toml").read_text()
    assert text == config.documented_toml(), (
        "configs/default.toml is out of date: regenerate it with "
        "`hexcube config show --doc > configs/default.toml`"
    )
    assert config.load(config.CONFIG_DIR / "default.toml") == config.load(None)  # comments only


@pytest.mark.parametrize("preset", config.presets())
def test_presets_validate(preset):
    cfg = config.load(preset)
    assert set(cfg) >= {"input", "tetrahedralize"}
