"""Tests of stage label (stages/label.py) and its artifacts (pipeline/artifacts/label.py)."""
import dataclasses
import json

import numpy as np
import pytest

from stages.label import LabelResult, label
from stages.mesh import shapes
from stages.mesh.errors import InvalidMeshError, NonManifoldError


@pytest.mark.parametrize("method", ["closest", "graphcut"])
def test_axis_aligned_box_six_valid_charts(method):
    V, F = shapes.box(edge=0.1)
    r = label(V, F, V, method=method)
    g = r.metrics.labeling
    assert (g.charts, g.boundaries, g.corners) == (6, 12, 8)
    assert g.valid and g.monotone
    assert r.metrics.n_changed_by_cleanup == 0 and r.metrics.n_changed_by_graphcut == 0
    assert r.L.dtype == np.int8 and r.L.flags.c_contiguous and r.L.shape == (len(F),)


@pytest.mark.parametrize("method", ["closest", "graphcut"])
def test_sphere_six_valid_charts(method):
    V, F = shapes.sphere(edge=0.1)
    r = label(V, F, V, method=method)
    g = r.metrics.labeling
    assert g.charts == 6 and g.valid
    assert 0.80 < g.mean_fidelity < 0.86   # analytic area mean of max|n_i| on the sphere is 0.8333..


@pytest.mark.parametrize("make", [shapes.torus, shapes.l_block, shapes.staircase, shapes.default_model])
def test_shapes_valid(make):
    V, F = make()
    r = label(V, F, V)
    assert r.metrics.labeling.valid, r.metrics.labeling


def test_on_tet_mesh_boundary_with_interior_vertices():
    from stages.tetrahedralize import tetrahedralize

    V, F = shapes.l_block(edge=0.2)
    t = tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)
    assert len(t.X) > len(np.unique(t.F))   # interior vertices exist and must be ignored
    r = label(t.X, t.F, t.X)
    assert (r.metrics.labeling.charts, r.metrics.labeling.corners) == (8, 12)
    assert r.metrics.labeling.valid
    assert r.metrics.mean_fidelity_input == pytest.approx(1.0)


def test_deformed_geometry_drives_the_labels():
    """Labels come from Y; input fidelity is measured on X."""
    V, F = shapes.box(edge=0.2)
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])  # 90° about z: +X faces of X become +Y faces of Y
    r = label(V @ R.T, F, V, method="closest")
    c = V[F].mean(axis=1)
    assert (r.L[np.isclose(c[:, 0], V[:, 0].max())] == 2).all()
    assert r.metrics.labeling.mean_fidelity == pytest.approx(1.0)
    # on X only the ±Z faces (area 2·2·1 of 2·(2 + 1.2 + 0.6)) keep their label's direction; the others get 0
    assert r.metrics.mean_fidelity_input == pytest.approx(4.0 / 7.6)


def test_noisy_geometry_restored_by_cleanup():
    """A box whose vertices are jittered so that ~2 % of face normals leave their side's axis."""
    V, F = shapes.box(edge=0.1)
    rng = np.random.default_rng(0)
    interior = ~((np.isclose(V, 0) | np.isclose(V, V.max(axis=0))).sum(axis=1) >= 2)  # not on box edges
    pick = interior & (rng.random(len(V)) < 0.01)
    Y = V.copy()
    Y[pick] += rng.normal(scale=0.3, size=(int(pick.sum()), 3))
    raw = label(Y, F, V, method="closest", cleanup=False).metrics.labeling
    assert raw.charts > 6
    r = label(Y, F, V, method="closest", cleanup=True)
    assert r.metrics.labeling.charts == 6 and r.metrics.labeling.valid
    assert r.metrics.n_changed_by_cleanup > 0


def test_inputs_unchanged_deterministic_and_metrics_json():
    V, F = shapes.torus(edge=0.15)
    V0, F0 = V.copy(), F.copy()
    a = label(V, F, V)
    b = label(V, F, V)
    assert (V == V0).all() and (F == F0).all()
    assert (a.L == b.L).all() and a.metrics == b.metrics
    assert isinstance(a, LabelResult)
    m = dataclasses.asdict(a.metrics)
    json.dumps(m)
    assert set(m["labeling"]) >= {"charts", "invalid_charts", "invalid_boundaries", "invalid_corners",
                                  "turning_points", "valid"}


def test_bad_inputs_raise():
    V, F = shapes.box(edge=0.25)
    with pytest.raises(ValueError, match="method must be one of"):
        label(V, F, V, method="nearest")
    with pytest.raises(InvalidMeshError, match="Y must have the shape of X"):
        label(V[:-1], F, V)
    with pytest.raises(NonManifoldError, match="not closed"):
        label(V, F[:-1], V)


def test_artifacts(tmp_path):
    from pipeline.artifacts import label as artifacts
    from pipeline import files
    from stages.tetrahedralize import tetrahedralize

    V, F = shapes.box(edge=0.25)
    t = tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)
    r = label(t.X, t.F, t.X)
    artifacts.write(r, {"Y": t.X, "F": t.F, "X": t.X}, tmp_path)
    names = {p.name for p in tmp_path.iterdir()}
    assert {"labeling.txt", "surface.obj", "labels_input.png", "labels_deformed.png",
            "labeling_report.json"} <= names
    assert (files.read_labels(tmp_path / "labeling.txt") == r.L).all()
    rep = json.loads((tmp_path / "labeling_report.json").read_text())
    assert rep["report"]["valid"] is True and rep["details"]["invalid_charts"] == []
    obj = (tmp_path / "surface.obj").read_text().splitlines()
    assert sum(1 for s in obj if s.startswith("f ")) == len(t.F)
    assert sum(1 for s in obj if s.startswith("v ")) == len(np.unique(t.F))
