import numpy as np
import pytest

from collect.cell import perception as P


def rect_mask(h=360, w=640, box=(100, 50, 300, 250)):
    m = np.zeros((h, w), bool)
    x0, y0, x1, y1 = box
    m[y0:y1, x0:x1] = True
    return m


BLUE_ON_PINK = P.GarmentPerception((24, 67, 230), (255, 168, 220), 4)


@pytest.mark.parametrize("cloth", [(24, 67, 230), (12, 34, 115), (230, 31, 31), (31, 168, 61)])
def test_colour_rule_separates_the_garment_from_the_mat_and_its_shading(cloth):
    p = P.GarmentPerception(cloth, (255, 168, 220), 4)
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[:] = (255, 168, 220)  # pink mat
    rgb[1:3, 1:3] = cloth
    rgb[1, 2] = np.asarray(cloth) * 0.6  # a fold in shadow is still garment
    m = p.mask(rgb)
    assert m.sum() == 4 and m[1, 1] and m[1, 2] and not m[0, 0]
    assert p.coverage(m) == 1.0


def test_perception_measures_colours_and_flat_area_from_an_image_with_known_garment():
    rgb = np.zeros((40, 60, 3), np.uint8)
    rgb[:] = (255, 168, 220)
    truth = np.zeros((40, 60), bool)
    truth[10:30, 20:40] = True
    rgb[truth] = (230, 31, 31)
    p = P.GarmentPerception.measure(rgb, truth)
    np.testing.assert_allclose(p.garment_rgb, (230, 31, 31)) and np.testing.assert_allclose(
        p.background_rgb, (255, 168, 220)
    )
    assert p.flat_px == 400 and P.GarmentPerception.from_dict(p.to_dict()) == p


def test_mask_rejects_wrong_image_shape_and_alike_colours():
    with pytest.raises(ValueError, match=r"rgb: expected an \(H, W, 3\) uint8 image"):
        BLUE_ON_PINK.mask(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="too alike"):
        P.GarmentPerception((250, 170, 220), (255, 168, 220), 1)


def test_coverage_com_and_edge_band_of_a_rectangle():
    m = rect_mask()
    assert P.coverage_px(m) == 200 * 200
    assert P.GarmentPerception((0, 0, 255), (255, 0, 0), 80_000).coverage(m) == pytest.approx(0.5)
    np.testing.assert_allclose(P.center_of_mass(m), [199.5, 149.5])
    band = P.edge_band(m, 40)
    assert band[150, 100] and band[150, 139] and not band[150, 141] and not band[150, 200]
    assert not (band & ~m).any()  # the band lies on the garment


def test_nearest_background_and_garment_pixels():
    m = rect_mask()
    np.testing.assert_array_equal(P.nearest_background(m, (110, 150)), [99, 150])
    np.testing.assert_array_equal(P.nearest_garment(m, (20, 150)), [100, 150])


def test_into_garment_keeps_a_point_on_it_and_moves_one_beside_it_inside_the_edge():
    m = rect_mask()  # x 100..299, y 50..249
    on = np.array([150.0, 150.0])
    assert P.into_garment(m, on, 15.0) is on
    np.testing.assert_array_equal(P.into_garment(m, (20, 150), 0.0), [100, 150])
    np.testing.assert_array_equal(P.into_garment(m, (20, 150), 15.0), [115, 150])
    sliver = rect_mask(box=(100, 50, 105, 250))  # 5 px wide: 15 px in would leave it
    np.testing.assert_array_equal(P.into_garment(sliver, (20, 150), 15.0), [100, 150])
    np.testing.assert_array_equal(P.into_garment(np.zeros_like(m), (20, 150), 15.0), [20, 150])


def test_edge_pull_moves_outwards_from_the_centre():
    m = rect_mask()
    p0 = np.array([105.0, 150.0])  # near the left edge, level with the centre
    p1 = P.edge_pull_place(m, p0, 23)
    np.testing.assert_allclose(p1, [105 - 46, 150], atol=0.5)


def test_empty_mask_has_no_centre():
    assert P.center_of_mass(np.zeros((10, 10), bool)) is None
