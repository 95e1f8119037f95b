"""Closest points on an input surface and on its sharp feature edges, from AABB trees built once.

Postprocess moves hex boundary points many times (smoothing sweeps, fold release, the min-SJ
optimiser); each move ends with a projection. ``igl.point_mesh_squared_distance`` builds its tree on
every call; this keeps one tree per element set.
"""
from __future__ import annotations

import numpy as np

#: point kinds understood by :meth:`SurfaceProjector.project`
ON_FACE, ON_FEATURE = 0, 1


class SurfaceProjector:
    """Projection onto the faces ``F`` of ``X`` and onto its feature edges ``feature_edges``.

    Parameters
    ----------
    X : (nX, 3) float64; F : (nF, 3) int triangles; feature_edges : (k, 2) int edges of X (may be empty).

    Examples
    --------
    >>> X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    >>> proj = SurfaceProjector(X, np.array([[0, 1, 2]]), np.array([[0, 1]]))
    >>> proj.onto_faces(np.array([[0.2, 0.2, 1.0]])).round(3).tolist()
    [[0.2, 0.2, 0.0]]
    >>> proj.onto_features(np.array([[0.2, 0.2, 1.0]])).round(3).tolist()
    [[0.2, 0.0, 0.0]]
    """

    def __init__(self, X, F, feature_edges=None):
        import igl

        self.X = np.ascontiguousarray(X, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        E = np.zeros((0, 2)) if feature_edges is None else feature_edges
        self.E = np.ascontiguousarray(E, dtype=np.int64).reshape(-1, 2)
        self._faces = igl.AABB()
        self._faces.init(self.X, self.F)
        self._edges = None
        if len(self.E):
            self._edges = igl.AABB()
            self._edges.init(self.X, self.E)

    def closest_faces(self, points):
        """(n, 3) closest points on the faces and (n,) the face of each."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if not len(points):
            return points.copy(), np.zeros(0, dtype=np.int64)
        _, face, C = self._faces.squared_distance(self.X, self.F, points)
        return C, face

    def onto_faces(self, points):
        """(n, 3) closest points on the faces."""
        return self.closest_faces(points)[0]

    def onto_features(self, points):
        """(n, 3) closest points on the feature edges (the points themselves when there are none)."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if self._edges is None or not len(points):
            return points.copy()
        return self._edges.squared_distance(self.X, self.E, points)[2]

    def feature_squared_distances(self, points):
        """(n,) squared distances to the feature edges (+inf when there are none)."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if self._edges is None or not len(points):
            return np.full(len(points), np.inf)
        return self._edges.squared_distance(self.X, self.E, points)[0]

    def closest_feature_edges(self, points):
        """(n,) index into ``E`` of the feature edge closest to each point (-1 when there are none)."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if self._edges is None or not len(points):
            return np.full(len(points), -1, dtype=np.int64)
        return np.asarray(self._edges.squared_distance(self.X, self.E, points)[1], dtype=np.int64)

    def feature_directions(self, points):
        """(n, 3) unit directions of the feature edges closest to ``points`` (zeros when there are none)."""
        edge = self.closest_feature_edges(points)
        if not len(edge) or edge[0] < 0:
            return np.zeros((len(edge), 3))
        d = self.X[self.E[edge, 1]] - self.X[self.E[edge, 0]]
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def project(self, points, kind):
        """Points of kind ``ON_FACE`` onto the faces, ``ON_FEATURE`` onto the feature edges, others unchanged."""
        out = np.array(points, dtype=np.float64).reshape(-1, 3)
        kind = np.asarray(kind)
        for k, onto in ((ON_FACE, self.onto_faces), (ON_FEATURE, self.onto_features)):
            at = kind == k
            if at.any():
                out[at] = onto(out[at])
        return out
