"""Config validation: unknown tables and keys, types, ranges, Literal choices, overrides."""
import pytest

import toy_stages  # noqa: F401  (the toy registry below imports it by name)
from pipeline import config, registry
from pipeline.errors import ConfigError


@pytest.fixture(autouse=True)
def toy(monkeypatch):
    monkeypatch.setattr(registry, "ALL_STAGES", (
        registry.Stage("a", "toy_stages", "stage_a", {"V": "input.V", "F": "input.F"}, {"scale": (0.0, 10.0)}),
        registry.Stage("b", "toy_stages", "stage_b", {"Xa": "a.Xa"}),
    ))


def write(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


def test_defaults_come_from_signatures():
    cfg = config.load(None)
    assert cfg["a"] == {"scale": 1.0}
    assert cfg["b"] == {"offset": 0.0, "mode": "plain", "fail": False, "max_value": float("inf")}
    assert cfg["input"] == {"allow_multiple_components": False}


def test_unknown_key_names_file_table_key_and_suggestion(tmp_path):
    p = write(tmp_path, "[b]\nofset = 1.0\n")
    with pytest.raises(ConfigError, match=r"c\.toml: unknown key 'ofset' in \[b\]; did you mean 'offset'"):
        config.load(p)


def test_unknown_table(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown table \[bb\]; did you mean \[b\]"):
        config.load(write(tmp_path, "[bb]\noffset = 1\n"))


def test_bad_type(tmp_path):
    with pytest.raises(ConfigError, match=r"\[a\] scale must be a number, got 'big'"):
        config.load(write(tmp_path, '[a]\nscale = "big"\n'))
    with pytest.raises(ConfigError, match=r"allow_multiple_components must be true or false"):
        config.load(None, ["input.allow_multiple_components=1"])


def test_out_of_range():
    with pytest.raises(ConfigError, match=r"\[a\] scale = 11.0 is out of range \[0.0, 10.0\]"):
        config.load(None, ["a.scale=11"])


def test_literal_lists_choices():
    with pytest.raises(ConfigError, match=r"mode = 'odd' is not one of \{'plain', 'fancy'\}"):
        config.load(None, ["b.mode=odd"])


def test_bad_override_format_and_key():
    with pytest.raises(ConfigError, match="must look like section.key=value"):
        config.load(None, ["scale=2"])
    with pytest.raises(ConfigError, match="unknown key 'scal' in \\[a\\]"):
        config.load(None, ["a.scal=2"])


def test_invalid_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(write(tmp_path, "[a\n"))
    with pytest.raises(ConfigError, match="does not exist"):
        config.load(tmp_path / "nope.toml")


def test_override_wins_and_show_round_trips(tmp_path):
    cfg = config.load(write(tmp_path, "[a]\nscale = 2.0\n"), ["a.scale=3"])
    assert cfg["a"]["scale"] == 3.0
    text = config.to_toml(cfg)
    assert config.load(write(tmp_path, text)) == cfg


def test_cli_error_messages_keep_the_table_name(capsys):
    """The CLI prints errors through rich; ``[b]`` in a message is text, not markup (it was swallowed)."""
    from pipeline import cli

    assert cli.main(["config", "show", "--set", "b.ofset=1"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "unknown key 'ofset' in [b]; did you mean 'offset'?" in err


def test_cli_says_when_it_falls_back_and_when_it_refines_the_grid():
    import io

    from rich.console import Console

    from pipeline import cli

    buffer = io.StringIO()
    hooks = cli._ProgressHooks(Console(file=buffer, width=300), quiet=True)
    hooks.quiet = False  # messages without the live progress display
    hooks.fallback("polycube", {"fallback.type": "UntangleError", "fallback.error": "[X] charts " + "x" * 300})
    hooks.refine("postprocess", "2 of 9 hexes remain inverted")
    hooks.refine_tets({"pipeline.refined_after": "polycube: Xp has 3 inverted tets", "pipeline.tet_edge_factor": 0.5})
    text = buffer.getvalue()
    assert "polycube: Xp has 3 inverted tets; meshing again from a tet mesh with edges 0.50 x as long" in text
    assert "polycube failed (UntangleError: [X] charts" in text and "…" in text and "x" * 201 not in text
    assert "postprocess failed on the grid mesh (2 of 9 hexes remain inverted); meshing again" in text
