"""Stage tetrahedralize: positive tets whose boundary matches the input surface."""
import numpy as np
import pytest

from pipeline import io
from pipeline.files import write_tets
from stages.mesh import shapes
from stages.mesh.simplices import signed_volume, tet_volumes
from stages.tetrahedralize import tetrahedralize


@pytest.fixture(scope="module")
def lblock():
    return shapes.l_block(edge=0.25)


def test_tetgen_keeps_the_input_surface_exactly(lblock):
    V, F = lblock
    r = tetrahedralize(V, F, backend="tetgen")
    assert (tet_volumes(r.X, r.T) > 0).all()
    assert r.metrics.hausdorff_rel == 0.0
    assert signed_volume(r.X, r.F) == pytest.approx(signed_volume(V, F), rel=1e-12)
    assert tet_volumes(r.X, r.T).sum() == pytest.approx(signed_volume(V, F), rel=1e-9)


def test_pytetwild_boundary_within_envelope(lblock):
    V, F = lblock
    r = tetrahedralize(V, F, backend="pytetwild", epsilon=1e-3)
    assert (tet_volumes(r.X, r.T) > 0).all()
    # fTetWild keeps the boundary inside an envelope of epsilon x bbox diagonal
    assert r.metrics.hausdorff_rel < 2e-3
    assert signed_volume(r.X, r.F) == pytest.approx(signed_volume(V, F), rel=1e-2)
    assert r.metrics.n_tets == len(r.T) > 0 and r.metrics.backend == "pytetwild"


def test_pytetwild_time_limit_is_a_clear_error(lblock):
    from stages.mesh.errors import StageFailedError

    V, F = lblock
    with pytest.raises(StageFailedError, match="did not finish within"):
        tetrahedralize(V, F, backend="pytetwild", timeout_s=0.01)


def test_tet_mesh_input_is_adopted(lblock, tmp_path):
    V, F = lblock
    r = tetrahedralize(V, F, backend="tetgen")
    write_tets(tmp_path, "in", r.X, r.T[:, [0, 2, 1, 3]])  # inverted on purpose: the reader re-orients
    for ext in (".mesh", ".vtu"):
        inp = io.load_input(str(tmp_path / f"in{ext}"))
        r2 = tetrahedralize(inp.V, inp.F, inp.T)
        assert r2.metrics.backend == "input" and len(r2.T) == len(r.T)
        assert (tet_volumes(r2.X, r2.T) > 0).all()


def test_inputs_are_not_mutated(lblock):
    V, F = lblock
    V0, F0 = V.copy(), F.copy()
    tetrahedralize(V, F, backend="tetgen")
    assert np.array_equal(V, V0) and np.array_equal(F, F0)


def test_dense_input_is_simplified_before_meshing():
    V, F = shapes.sphere(radius=1.0, edge=0.06)
    assert len(F) > 2000
    r = tetrahedralize(V, F, backend="pytetwild", max_input_faces=600)
    assert r.metrics.meshed_faces <= 660  # decimation lands near its target
    assert (tet_volumes(r.X, r.T) > 0).all()
    # a 600-face sphere chords the original by about (edge^2 / 8r): well under 1% of the diagonal
    assert r.metrics.hausdorff_rel < 5e-3
    assert signed_volume(r.X, r.F) == pytest.approx(signed_volume(V, F), rel=0.03)
