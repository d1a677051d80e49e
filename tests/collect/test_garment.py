import numpy as np

from collect.cell.garment import KEYPOINT_NAMES, build_tshirt


def test_tshirt_mesh_is_a_single_connected_sheet_with_its_keypoints():
    g = build_tshirt(0.30, 0.38, 0.12, 0.035)
    assert 100 < len(g.vertices) < 250
    assert set(np.unique(g.triangles)) == set(range(len(g.vertices)))  # no stray vertex
    a, b, c = (g.vertices[g.triangles[:, i]] for i in range(3))
    tri_area = 0.5 * np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]).sum()
    assert abs(tri_area - g.area) / g.area < 0.01  # the triangles tile the outline
    kp = {k: g.vertices[i] for k, i in g.keypoints.items()}
    assert list(g.keypoints) == list(KEYPOINT_NAMES)
    assert kp["collar"][1] > 0.1 and abs(kp["collar"][0]) < 0.03  # top centre
    assert kp["left_sleeve"][0] < -0.2 and kp["right_sleeve"][0] > 0.2
    assert kp["left_base"][1] < -0.18 and kp["right_base"][1] < -0.18
    np.testing.assert_allclose(kp["left_base"] * [-1, 1], kp["right_base"], atol=1e-9)  # symmetric
