import numpy as np
import pytest

from collect import perception as P


def rect_mask(h=360, w=640, box=(100, 50, 300, 250)):
    m = np.zeros((h, w), bool)
    x0, y0, x1, y1 = box
    m[y0:y1, x0:x1] = True
    return m


def test_colour_threshold_separates_blue_cloth_from_pink_mat():
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[:] = (255, 168, 220)  # pink mat
    rgb[1:3, 1:3] = (24, 67, 230)  # blue cloth
    m = P.garment_mask(rgb)
    assert m.sum() == 4 and m[1, 1] and not m[0, 0]


def test_mask_rejects_wrong_image_shape():
    with pytest.raises(ValueError, match=r"rgb: expected an \(H, W, 3\) uint8 image"):
        P.garment_mask(np.zeros((4, 4), np.uint8))


def test_coverage_com_and_edge_band_of_a_rectangle():
    m = rect_mask()
    assert P.coverage_px(m) == 200 * 200
    assert P.coverage(m, flat_px=80_000) == pytest.approx(0.5)
    np.testing.assert_allclose(P.center_of_mass(m), [199.5, 149.5])
    band = P.edge_band(m, 40)
    assert band[150, 100] and band[150, 139] and not band[150, 141] and not band[150, 200]
    assert not (band & ~m).any()  # the band lies on the garment


def test_nearest_background_and_garment_pixels():
    m = rect_mask()
    np.testing.assert_array_equal(P.nearest_background(m, (110, 150)), [99, 150])
    np.testing.assert_array_equal(P.nearest_garment(m, (20, 150)), [100, 150])


def test_edge_pull_moves_outwards_from_the_centre():
    m = rect_mask()
    p0 = np.array([105.0, 150.0])  # near the left edge, level with the centre
    p1 = P.edge_pull_place(m, p0, 23)
    np.testing.assert_allclose(p1, [105 - 46, 150], atol=0.5)


def test_empty_mask_has_no_centre():
    assert P.center_of_mass(np.zeros((10, 10), bool)) is None
