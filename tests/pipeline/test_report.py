"""HTML run report on a toy run folder: embedded pictures, metrics, headline, failure, a real browser."""
import argparse
import base64
import json
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from pipeline import config, registry, report, runner
from pipeline.files import write_obj
from stages.mesh import shapes
from stages.postprocess import HexQuality

VERSION = 1
CHROMIUM = Path("/usr/bin/chromium")


@dataclass(frozen=True)
class HexMetrics:
    hex: HexQuality
    untangled: bool


@dataclass(frozen=True)
class HexResult:
    P: np.ndarray
    metrics: HexMetrics


def stage_hex(Xb):
    """Toy final stage whose metrics carry the ``hex`` group of the real postprocess stage."""
    return HexResult(P=Xb * 1.0, metrics=HexMetrics(HexQuality(1234, 0.1875, 0.9125, 0, 3, 0.00412), True))


@pytest.fixture
def toy_run(monkeypatch, tmp_path):
    """A finished toy run a -> b -> h with a PNG in the folders of a (two) and h (one)."""
    monkeypatch.setattr(registry, "ALL_STAGES", (
        registry.Stage("a", "toy_stages", "stage_a", {"V": "input.V", "F": "input.F"}),
        registry.Stage("b", "toy_stages", "stage_b", {"Xa": "a.Xa"}),
        registry.Stage("h", "test_report", "stage_hex", {"Xb": "b.Xb"}),
    ))
    monkeypatch.setattr(registry.Stage, "writer", lambda self: None)
    V, F = shapes.box((1.0, 1.0, 1.0), edge=0.5)
    src = tmp_path / "cube.obj"
    write_obj(src, V, F)
    out = tmp_path / "run"
    result = runner.run(str(src), out, config.load(None, ["b.offset=0.25"]))
    _png(out / "01_a" / "a_after.png", "after")
    _png(out / "01_a" / "a_before.png", "before")
    _png(out / "03_h" / "sj_histogram.png", "hist")
    return out, result


def _png(path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(2, 1.5))
    ax.plot([0, 1], [0, 1])
    ax.set_title(title)
    fig.savefig(path, dpi=50)
    plt.close(fig)


def test_report_embeds_every_picture_in_pipeline_order(toy_run):
    out, _ = toy_run
    page = report.write_report(out).read_text()
    srcs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(srcs) == 3
    assert base64.b64decode(srcs[0]) == (out / "01_a" / "a_before.png").read_bytes()  # "before" first
    assert base64.b64decode(srcs[1]) == (out / "01_a" / "a_after.png").read_bytes()
    caps = re.findall(r"<figcaption>(.*?)</figcaption>", page)
    assert caps == ["A: before", "A: after", "H: SJ histogram"]
    assert not re.search(r"""(src|href)=["'](https?:|//|file:)""", page)  # self-contained
    assert "<script" not in page and "<link" not in page


def test_report_shows_outcome_metrics_times_and_headline(toy_run):
    out, result = toy_run
    page = report.write_report(out, rows=result.rows).read_text()
    assert "<h1>cube.obj</h1>" in page
    assert "Success" in page and "all 4 stages completed" in page
    assert '<td>value</td><td class="num">0.25</td>' in page         # stage b's metric (its offset)
    assert re.search(r"<td>untangled</td><td[^>]*>yes</td>", page)     # bools as yes/no
    assert page.count('class="pill computed"') == 4                   # cache state from the rows
    for label, value in [("hexes", "1,234"), ("min SJ", "0.1875"), ("mean SJ", "0.9125"),
                         ("SJ &lt; 0.2", "3"), ("Hausdorff / bbox diag.", "0.00412")]:
        assert f'<div class="v">{value}</div><div class="k">{label}</div>' in page
    again = report.write_report(out).read_text()                      # without rows: stored folders
    assert again.count(">stored</span>") == 4


def test_report_names_the_failed_stage_and_ignores_leftovers(toy_run):
    out, _ = toy_run
    shutil.rmtree(out / "02_b")
    (out / report.FAILURE).write_text(json.dumps(
        {"stage": "b", "error": "StageFailedError", "message": "b could not finish."}))
    page = report.write_report(out).read_text()
    assert "Failed at b" in page and "StageFailedError" in page and "b could not finish." in page
    assert "missing: b" in page
    assert "left over (older run)" in page                            # 03_h predates the failure
    assert "1,234" not in page and "SJ histogram" not in page          # its headline and picture are not shown
    (out / report.FAILURE).unlink()
    assert "its folder is missing" in report.write_report(out).read_text()


def test_report_until_stage_is_a_success(toy_run):
    out, _ = toy_run
    shutil.rmtree(out / "03_h")
    assert "Failed at h" in report.write_report(out).read_text()
    assert "Success" in report.write_report(out, stages=["a", "b"]).read_text()


def test_report_refuses_a_folder_without_stages(tmp_path):
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match="does not exist"):
        report.write_report(tmp_path / "nope")
    with pytest.raises(ConfigError, match="holds no stage folders"):
        report.write_report(tmp_path)


@pytest.mark.parametrize("value, text", [
    (True, "yes"), (12345, "12,345"), (0.123456, "0.1235"), (2.5e-7, "2.500e-07"), (0.0, "0"),
    (None, "\u2014"), ("pytetwild", "pytetwild"), ([1, 2.5], "1, 2.5"), ([], "none"),
])
def test_format_value(value, text):
    assert report.format_value(value) == text


def test_caption_drops_the_repeated_stage_name():
    assert report.caption("repair", "repair_before.png") == "Repair: before"
    assert report.caption("postprocess", "sj_histogram.png") == "Postprocess: SJ histogram"
    assert report.caption("label", "labels_input.png") == "Label: labels input"


def test_report_subcommand(toy_run, capsys):
    out, _ = toy_run
    parser = argparse.ArgumentParser(prog="hexcube")
    report.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["report", "--out", str(out)])
    assert report.command(args) == 0
    assert (out / "report.html").is_file()
    assert "--out DIR" in parser._subparsers._group_actions[0].choices["report"].format_help()


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_report_renders_in_headless_chromium(toy_run, tmp_path):
    out, _ = toy_run
    page = report.write_report(out)
    shot = tmp_path / "report.png"
    with tempfile.TemporaryDirectory() as profile:
        subprocess.run(
            [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={profile}",
             f"--screenshot={shot}", "--window-size=1280,1600", page.resolve().as_uri()],
            check=True, capture_output=True, timeout=90,
        )
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    import matplotlib.image

    img = matplotlib.image.imread(shot)
    assert img.shape[:2] == (1600, 1280)
    assert img[..., :3].std() > 0.05   # not a blank page


def test_the_hex_quality_section_says_where_a_sharp_edge_bounds_the_minimum():
    summary = {"hex.min_scaled_jacobian": 0.212, "postprocess.worst_hex_center": [1.0, 2.0, 3.0],
               "postprocess.worst_hex_edge_deg": 38.4}
    assert "has a corner on an input edge of 38.4" in report._headline(summary)
    assert "input edge" not in report._headline(dict(summary, **{"postprocess.worst_hex_edge_deg": 180.0}))
