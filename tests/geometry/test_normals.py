"""The one vertex-normal formula (geometry.normals)."""
import numpy as np

from geometry.normals import vertex_normals


def test_vertex_normals_flat_quad():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [5, 5, 5]], float)
    n = vertex_normals(v, np.array([[0, 1, 2], [0, 2, 3]]))
    np.testing.assert_allclose(n[:4], np.tile([0, 0, 1.0], (4, 1)))
    np.testing.assert_array_equal(n[4], 0.0)  # unreferenced vertex


def test_vertex_normals_are_area_weighted():
    # a big triangle in z = 0 and a small one in x = 0 share vertex 0: its normal leans to the bigger one
    v = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0.1, 0], [0, 0, 0.1]], float)
    n = vertex_normals(v, np.array([[0, 1, 2], [0, 3, 4]]))
    expected = np.array([0.1 * 0.1, 0.0, 2.0 * 2.0])
    np.testing.assert_allclose(n[0], expected / np.linalg.norm(expected))
