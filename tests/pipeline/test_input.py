"""Bad input is refused with a specific message, a non-zero exit code and no output folder."""
import numpy as np
import pytest

from pipeline import cli, io
from pipeline.files import write_obj
from stages.mesh import shapes
from stages.mesh.errors import DegenerateError, NonManifoldError, ReadError


def box(offset=(0.0, 0.0, 0.0)):
    V, F = shapes.box((1.0, 1.0, 1.0), edge=0.5)
    return V + np.asarray(offset), F


def write_stl_soup(path, V, F):
    import trimesh

    soup = trimesh.Trimesh(V[F].reshape(-1, 3), np.arange(3 * len(F)).reshape(-1, 3), process=False)
    soup.export(path)


def run_cli(path, tmp_path, capsys):
    out = tmp_path / "out"
    code = cli.main(["run", "--input", str(path), "--out", str(out), "--until", "tetrahedralize", "-q"])
    return code, capsys.readouterr().err, out


def two_boxes_sharing_an_edge():
    V1, F1 = box()
    V2, F2 = box((1.0, 1.0, 0.0))  # touches the first box along the edge x = y = 1
    return np.vstack([V1, V2]), np.vstack([F1, F2 + len(V1)])


CASES = {
    "open box": (lambda: (box()[0], box()[1][1:]), "is not closed: 3 boundary edges"),
    "non-manifold edge": (two_boxes_sharing_an_edge, "is not edge-manifold"),
    "two components": (lambda: (np.vstack([box()[0], box((3, 0, 0))[0]]),
                                np.vstack([box()[1], box()[1] + len(box()[0])])), "2 separate components"),
    "degenerate triangle": (lambda: (box()[0], np.vstack([box()[1], [[0, 0, 1]]])), "degenerate triangles"),
}


@pytest.mark.parametrize("case", CASES)
def test_invalid_surfaces_are_refused(case, tmp_path, capsys):
    make, message = CASES[case]
    V, F = make()
    path = tmp_path / "bad.obj"
    write_obj(path, V, F)
    code, err, out = run_cli(path, tmp_path, capsys)
    assert code == cli.EXIT_INPUT
    assert message in " ".join(err.split())
    assert not out.exists(), "a refused input must not leave an output folder"


def test_empty_file(tmp_path, capsys):
    path = tmp_path / "empty.obj"
    path.write_text("")
    code, err, out = run_cli(path, tmp_path, capsys)
    assert code == cli.EXIT_INPUT and "is empty" in err and not out.exists()


def test_missing_and_unsupported_files(tmp_path, capsys):
    code, err, _ = run_cli(tmp_path / "nope.obj", tmp_path, capsys)
    assert code == cli.EXIT_INPUT and "does not exist" in err
    bad = tmp_path / "model.xyz"
    bad.write_text("1 2 3\n")
    code, err, _ = run_cli(bad, tmp_path, capsys)
    assert code == cli.EXIT_INPUT and "unsupported extension '.xyz'" in err


def test_nan_coordinates(tmp_path, capsys):
    V, F = box()
    V[3, 1] = np.nan
    path = tmp_path / "nan.obj"
    write_obj(path, V, F)
    code, err, out = run_cli(path, tmp_path, capsys)
    assert code == cli.EXIT_INPUT and "non-finite coordinates" in err and not out.exists()


def test_unreadable_file(tmp_path):
    path = tmp_path / "garbage.stl"
    path.write_bytes(b"\x00\x01binary garbage" * 3)
    with pytest.raises(ReadError, match="could not be read|holds no triangles"):
        io.load_input(str(path))


def test_inward_box_is_flipped_and_reported(tmp_path):
    V, F = box()
    path = tmp_path / "inward.obj"
    write_obj(path, V, F[:, ::-1])
    res = io.load_input(str(path))
    assert res.metrics.flipped_to_outward
    from stages.mesh.simplices import signed_volume

    assert signed_volume(res.V, res.F) == pytest.approx(1.0)


def test_stl_soup_is_merged(tmp_path):
    V, F = box()
    path = tmp_path / "soup.stl"
    write_stl_soup(path, V, F)
    res = io.load_input(str(path))
    assert res.metrics.merged_vertices == 3 * len(F) - len(V)
    assert len(res.V) == len(V) and len(res.F) == len(F)


def test_pinched_vertex_is_refused():
    V1, F1 = box()
    V2, F2 = box((1.0, 1.0, 1.0))  # shares only the corner (1, 1, 1)
    from stages.mesh.surface import clean

    with pytest.raises(NonManifoldError, match="not vertex-manifold"):
        clean(np.vstack([V1, V2]), np.vstack([F1, F2 + len(V1)]), allow_multiple_components=True)


def test_duplicate_triangles_are_refused():
    V, F = box()
    from stages.mesh.surface import clean

    with pytest.raises(DegenerateError, match="duplicate triangles"):
        clean(V, np.vstack([F, F[:1]]))


def test_tolerant_medit_reader(tmp_path):
    # count on the keyword's line, as some published files do
    path = tmp_path / "t.mesh"
    path.write_text(
        "MeshVersionFormatted 1\nDimension 3\nVertices 4\n0 0 0 0\n1 0 0 0\n0 1 0 0\n0 0 1 0\n"
        "Tetrahedra 1 1 2 3 4 0\nEnd\n"
    )
    V, F, T = io.read_medit(path)
    assert V.shape == (4, 3) and T.tolist() == [[0, 1, 2, 3]]
