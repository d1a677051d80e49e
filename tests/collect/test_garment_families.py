"""Garment families and a user's own mesh garment (docs/garments.md): their outlines, meshes and
keypoints, what is refused, and the simulated cell building, laying flat and seeing each of them."""

import functools
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import mujoco
import numpy as np
import pytest

from collect.cell.config import ConfigError, GarmentConfig, SimCellConfig
from collect.cell.garment import (
    FAMILIES,
    FAMILY_NAMES,
    KEYPOINT_NAMES,
    build_garment,
    build_tshirt,
    keypoints_path,
    load_mesh_garment,
    mesh_outline,
)
from collect.cell.sim import SimCell

PROCEDURAL = list(FAMILIES)


# ---- helpers: geometry checks and real mesh files ----------------------------------------------


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _is_simple(poly: np.ndarray) -> bool:
    """No two non-adjacent edges of the closed polygon cross."""

    def side(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    k = len(poly)
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        for j in range(i + 2, k):
            if (j + 1) % k == i:
                continue
            c, d = poly[j], poly[(j + 1) % k]
            if side(a, b, c) * side(a, b, d) < 0 and side(c, d, a) * side(c, d, b) < 0:
                return False
    return True


def _triangle_areas(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return 0.5 * ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])


def _boundary_vertices(t: np.ndarray) -> set[int]:
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() <= 2  # manifold
    return set(unique[counts == 1].ravel().tolist())


def _sample_sizes(name: str, n: int, seed: int = 0) -> list[dict]:
    """n sizes drawn within the family's ranges that it accepts (half of them at range ends)."""
    rng, fam, out = np.random.default_rng(seed), FAMILIES[name], []
    for i in range(5000):
        if len(out) == n:
            break
        s = {f: float(rng.choice([lo, hi]) if i % 2 else rng.uniform(lo, hi)) for f, (lo, hi, _) in fam.sizes.items()}
        try:
            GarmentConfig(family=name, **s)
        except ConfigError:
            continue
        out.append(s)
    assert len(out) == n, name
    return out


def write_obj(path, vertices, triangles, *, extras=True) -> None:
    """An OBJ as exporters write it: comments, normals, texture coordinates, v/vt/vn faces."""
    lines = ["# foldcell test garment", "o garment"] if extras else []
    lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in vertices]
    if extras:
        lines += ["vn 0 0 1", "vt 0 0"]
        lines += [f"f {a + 1}/1/1 {b + 1}/1/1 {c + 1}/1/1" for a, b, c in triangles]
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles]
    path.write_text("\n".join(lines) + "\n")


def write_ply(path, vertices, triangles, fmt: str = "ascii") -> None:
    """A PLY with an extra vertex property (a colour) besides x, y, z, as scanners write them."""
    header = (
        f"ply\nformat {fmt} 1.0\ncomment foldcell test garment\nelement vertex {len(vertices)}\n"
        "property float x\nproperty float y\nproperty double z\nproperty uchar red\n"
        f"element face {len(triangles)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    if fmt == "ascii":
        body = "".join(f"{x:.9f} {y:.9f} {z:.9f} 200\n" for x, y, z in vertices)
        body += "".join(f"3 {a} {b} {c}\n" for a, b, c in triangles)
        path.write_bytes(header.encode() + body.encode())
        return
    e = "<" if fmt == "binary_little_endian" else ">"
    v = np.zeros(len(vertices), [("x", e + "f4"), ("y", e + "f4"), ("z", e + "f8"), ("red", "u1")])
    v["x"], v["y"], v["z"], v["red"] = vertices[:, 0], vertices[:, 1], vertices[:, 2], 200
    f = np.zeros(len(triangles), [("n", "u1"), ("i", e + "i4", (3,))])
    f["n"], f["i"] = 3, triangles
    path.write_bytes(header.encode() + v.tobytes() + f.tobytes())


def write_keypoints(mesh_path, keypoints) -> None:
    keypoints_path(mesh_path).write_text(json.dumps(keypoints))


def skirt():
    """A user's own garment, not one of the families: a flared skirt, meshed in the test, its
    keypoints the waistband's centre and corners and the hem's corners."""
    outline = np.array([(0.21, -0.18), (0.13, 0.18), (0.0, 0.18), (-0.13, 0.18), (-0.21, -0.18)])
    v, t = mesh_outline(outline, 0.035)
    corners = dict(zip(("right_base", "right_sleeve", "collar", "left_sleeve", "left_base"), outline))
    kp = {k: int(np.argmin(np.linalg.norm(v - corners[k], axis=1))) for k in KEYPOINT_NAMES}
    return v, t, kp


def as_file_mesh(v2: np.ndarray) -> np.ndarray:
    """Vertices as a file holds them: off centre, 0.4 mm above the mat."""
    return np.c_[v2 + [1.0, 2.0], np.full(len(v2), 4e-4)]


# ---- the default is today's shirt ---------------------------------------------------------------


def test_the_default_garment_is_the_calibrated_shirt_bit_for_bit():
    old = build_tshirt(0.30, 0.38, 0.12, 0.035)  # how sim.py built it before families
    # the shirt's mesh as it was (commit 9a46c42): 150 vertices, 241 triangles, these keypoint ids
    assert (len(old.vertices), len(old.triangles)) == (150, 241)
    assert old.keypoints == {"collar": 24, "left_sleeve": 37, "right_sleeve": 11, "left_base": 48, "right_base": 0}
    logged = {"chest_width": 0.30, "body_length": 0.38, "sleeve_length": 0.12, "spacing": 0.035}  # a log from before
    with SimCell() as cell:  # the calibrated cell
        meshes = [
            build_garment(GarmentConfig()),
            build_garment(SimCellConfig.from_dict({"garment": logged}).garment),
            build_garment(GarmentConfig(family="tshirt", chest_width=0.30, body_length=0.38, sleeve_length=0.12)),
            cell.mesh,
        ]
        assert cell.model.nflexvert == 150
    for new in meshes:
        for a, b in ((new.vertices, old.vertices), (new.triangles, old.triangles), (new.outline, old.outline)):
            assert a.dtype == b.dtype and np.array_equal(a, b)
        assert new.keypoints == old.keypoints and new.family == "tshirt"
    assert GarmentConfig().sizes() == {"chest_width": 0.30, "body_length": 0.38, "sleeve_length": 0.12}


# ---- the procedural families --------------------------------------------------------------------


@pytest.mark.parametrize("name", PROCEDURAL)
def test_every_family_is_one_flat_sheet_with_its_five_keypoints_at_any_size_in_range(name):
    for sizes in [{}] + _sample_sizes(name, 4):
        g = build_garment(GarmentConfig(family=name, **sizes))
        where = (name, sizes)
        assert g.family == name
        # the outline: counter-clockwise, simple, centred on its bounding box
        assert _signed_area(g.outline) > 0 and _is_simple(g.outline), where
        np.testing.assert_allclose(g.outline.max(0) + g.outline.min(0), 0.0, atol=1e-12)
        # the mesh: every vertex used, triangles counter-clockwise (normals up), tiling the outline
        assert set(np.unique(g.triangles).tolist()) == set(range(len(g.vertices))), where
        areas = _triangle_areas(g.vertices, g.triangles)
        assert (areas > 0).all() and abs(areas.sum() - g.area) < 1e-6 * g.area, where
        boundary = _boundary_vertices(g.triangles)
        # keypoints: five different outline vertices, left-right mirror pairs, collar on the centre line
        assert list(g.keypoints) == list(KEYPOINT_NAMES) and len(set(g.keypoints.values())) == 5, where
        assert set(g.keypoints.values()) <= boundary, where
        kp = {k: g.vertices[i] for k, i in g.keypoints.items()}
        assert abs(kp["collar"][0]) < 1e-9, where
        for side in ("sleeve", "base"):
            np.testing.assert_allclose(kp[f"left_{side}"] * [-1, 1], kp[f"right_{side}"], atol=1e-9)
            assert kp[f"left_{side}"][0] < 0 < kp[f"right_{side}"][0]
        assert kp["collar"][1] > kp["left_base"][1] and kp["left_sleeve"][1] > kp["left_base"][1], where
        assert np.allclose(kp["left_base"][1], g.outline[:, 1].min()), where  # the base corners are the bottom's


def test_every_family_the_config_accepts_has_a_mesh_and_the_reverse():
    assert list(FAMILIES) == list(GarmentConfig.FAMILY_SIZES) == list(GarmentConfig.PROPORTIONS)
    assert FAMILY_NAMES == (*FAMILIES, "mesh")
    for name, fam in FAMILIES.items():
        assert set(fam.sizes) <= set(GarmentConfig.SIZE_FIELDS) and "chest_width" in fam.sizes
        assert all(lo <= default <= hi for lo, hi, default in fam.sizes.values())
        GarmentConfig(family=name)  # its defaults keep its proportions


def test_the_sizes_mean_what_docs_garments_md_says():
    def extent(**kw):
        return np.ptp(build_garment(GarmentConfig(**kw)).outline, axis=0)

    np.testing.assert_allclose(extent(family="towel", chest_width=0.5, body_length=0.7), [0.5, 0.7])
    np.testing.assert_allclose(extent(family="tank", chest_width=0.4, body_length=0.6), [0.4, 0.6])
    np.testing.assert_allclose(extent(family="dress", chest_width=0.3, body_length=0.9, hem_width=0.6), [0.6, 0.9])
    for legs in ("shorts", "trousers"):
        g = build_garment(GarmentConfig(family=legs))
        s = GarmentConfig(family=legs).sizes()
        assert np.isclose(np.ptp(g.outline[:, 1]), s["body_length"])  # the outseam
        kp = {k: g.vertices[i] for k, i in g.keypoints.items()}
        assert np.isclose(kp["right_sleeve"][0] - kp["left_sleeve"][0], s["chest_width"])  # the waistband
        inner = g.outline[np.isclose(g.outline[:, 1], g.outline[:, 1].min()) & (g.outline[:, 0] > 0), 0].min()
        assert np.isclose(kp["right_base"][0] - inner, s["hem_width"])  # one leg's opening
    long, short = (build_garment(GarmentConfig(family=f)) for f in ("longsleeve", "tshirt"))
    assert np.ptp(long.outline[:, 0]) > np.ptp(short.outline[:, 0]) + 0.15  # long sleeves reach further


@pytest.mark.parametrize(
    "kw, needle",
    [
        (
            {"family": "skirt"},
            "garment.family='skirt': expected one of ['tshirt', 'longsleeve', 'tank', 'dress', "
            "'shorts', 'trousers', 'towel', 'mesh']",
        ),
        ({"chest_width": 0.9}, "garment.chest_width=0.9: expected >= 0.25 and <= 0.65 for family='tshirt'"),
        ({"family": "trousers", "body_length": 2.0}, "garment.body_length=2.0: expected >= 0.45 and <= 1.2 for family"),
        ({"chest_width": "wide"}, "garment.chest_width='wide': expected a finite number"),
        (
            {"family": "towel", "sleeve_length": 0.2},
            "garment.sleeve_length=0.2: family='towel' has no sleeve_length; it reads ['chest_width', 'body_length']",
        ),
        ({"family": "tshirt", "hem_width": 0.3}, "garment.hem_width=0.3: family='tshirt' has no hem_width"),
        ({"chest_width": 0.65, "body_length": 0.30}, "family='tshirt' needs body_length / chest_width in [0.9, 1.8]"),
        ({"sleeve_length": 0.30}, "family='tshirt' needs sleeve_length / chest_width in [0.25, 0.6]; got 1"),
        ({"family": "trousers", "sleeve_length": 0.45}, "needs (body_length - sleeve_length) / chest_width in [0.45"),
        ({"family": "dress", "chest_width": 0.3, "hem_width": 0.25}, "needs hem_width / chest_width in [1, 2.5]"),
        ({"family": "mesh"}, "garment.mesh_path=None: family='mesh' needs the path of an OBJ or PLY file"),
        ({"family": "mesh", "mesh_path": "a.stl"}, "garment.mesh_path='a.stl': expected a file ending in one of"),
        ({"mesh_path": "a.obj"}, "garment.mesh_path='a.obj': only family='mesh' reads a mesh file (family='tshirt')"),
        ({"family": "mesh", "mesh_path": "a.obj", "chest_width": 0.3}, "its size is the mesh file's"),
    ],
)
def test_bad_garment_configs_are_refused_naming_the_field_value_and_range(kw, needle):
    with pytest.raises(ConfigError) as err:
        GarmentConfig(**kw)
    assert needle in str(err.value)
    with pytest.raises(ConfigError, match="garment"):  # as the cell's (Hydra's) config gives them
        SimCellConfig.from_dict({"garment": kw})


def test_a_spacing_too_coarse_for_a_garment_is_refused_when_it_is_built():
    with pytest.raises(ConfigError, match=r"garment.spacing=0.2: too coarse for family='longsleeve' .*finer spacing"):
        build_garment(GarmentConfig(family="longsleeve", spacing=0.2))


def test_hydra_overrides_choose_a_family_at_its_own_default_sizes():
    from omegaconf import OmegaConf

    from collect.compose import compose

    raw = OmegaConf.to_container(compose(["cell.garment.family=trousers"]).cell, resolve=True)
    raw.pop("_target_"), raw.pop("_convert_")
    g = SimCellConfig.from_dict(raw).garment
    assert g.sizes() == {"chest_width": 0.24, "body_length": 0.46, "sleeve_length": 0.32, "hem_width": 0.12}


# ---- a user's own mesh file ---------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["obj", "obj-plain", "ascii", "binary_little_endian", "binary_big_endian"])
def test_a_mesh_file_loads_as_the_garment_it_holds(tmp_path, fmt):
    v, t, kp = skirt()
    t = t.copy()
    t[::2] = t[::2, ::-1]  # half the triangles clockwise, as some exporters leave them
    path = tmp_path / ("skirt.obj" if fmt.startswith("obj") else "skirt.ply")
    if fmt.startswith("obj"):
        write_obj(path, as_file_mesh(v), t, extras=fmt == "obj")
    else:
        write_ply(path, as_file_mesh(v), t, fmt)
    write_keypoints(path, kp)
    g = build_garment(GarmentConfig(family="mesh", mesh_path=str(path)))
    assert g.family == "mesh" and g.keypoints == kp
    np.testing.assert_allclose(g.vertices, v - (v.max(0) + v.min(0)) / 2, atol=1e-6)  # centred, ids kept
    assert (_triangle_areas(g.vertices, g.triangles) > 0).all()  # all made counter-clockwise
    assert {tuple(sorted(x)) for x in g.triangles.tolist()} == {tuple(sorted(x)) for x in t.tolist()}
    # the outline is the boundary loop, counter-clockwise, enclosing exactly the triangles
    assert set(_boundary_vertices(g.triangles)) == {
        int(np.argmin(np.linalg.norm(g.vertices - p, axis=1))) for p in g.outline
    }
    assert _signed_area(g.outline) > 0 and np.isclose(
        _signed_area(g.outline), _triangle_areas(g.vertices, g.triangles).sum()
    )


def _grid(n: int, size: float):
    """An n x n vertex grid, size metres square, two triangles per cell."""
    xs = np.linspace(0.0, size, n)
    v = np.array([(x, y) for y in xs for x in xs])
    tris = []
    for r in range(n - 1):
        for c in range(n - 1):
            i = r * n + c
            tris += [(i, i + 1, i + n + 1), (i, i + n + 1, i + n)]
    return v, np.array(tris)


def _without_triangles(v, t, drop):
    """The mesh less the triangles `drop` marks, unused vertices removed and ids renumbered."""
    t = t[~drop]
    used = np.unique(t)
    remap = -np.ones(len(v), int)
    remap[used] = np.arange(len(used))
    return v[used], remap[t]


def _spoil(case: str, v, t, kp):
    """The skirt spoiled as `case` says: (vertices 3-D, triangles, keypoints or None, "obj" or a PLY format)."""
    v3, fmt = as_file_mesh(v), "obj"
    if case == "not flat":
        v3[5, 2] += 0.002
    elif case == "millimetres":
        v3 = v3 * 1000
    elif case == "non-manifold":
        interior = sorted(set(range(len(v))) - _boundary_vertices(t))
        a = interior[0]
        b = next(int(x) for x in t[(t == a).any(1)].ravel() if x != a)  # an edge (a, b) already in two triangles
        v3 = np.r_[v3, [[v3[a, 0] + 0.05, v3[a, 1] + 0.2, v3[a, 2]]]]
        t = np.r_[t, [[a, b, len(v3) - 1]]]
    elif case == "no area":
        v3 = np.r_[v3, [(v3[0] + v3[1]) / 2]]  # on the edge (0, 1): a triangle on it is a line
        t = np.r_[t, [[0, 1, len(v3) - 1]]]
    elif case == "folded":
        v3 = np.array([(0, 0, 0), (0.3, 0, 0), (0.3, 0.3, 0), (0.0, 0.3, 0), (0.15, 0.4, 0)])
        t = np.array([(0, 1, 2), (0, 1, 3), (2, 3, 4)])  # two on the same side of edge (0, 1): one over the other
        kp = dict(zip(KEYPOINT_NAMES, range(5)))
    elif case == "unused vertex":
        v3 = np.r_[v3, [v3[0] + [0.01, 0.01, 0]]]
    elif case == "duplicate vertex":
        i = int(np.bincount(t.ravel()).argmax())  # a vertex of many triangles, stored again for one of them
        v3 = np.r_[v3, v3[i : i + 1]]
        t = t.copy()
        row = np.flatnonzero((t == i).any(1))[0]
        t[row][t[row] == i] = len(v3) - 1
    elif case == "hole":
        g, gt = _grid(12, 0.5)
        centre = g[gt].mean(1)
        g, gt = _without_triangles(g, gt, (np.abs(centre - 0.25) < 0.08).all(1))  # a 16 cm square out of the middle
        v3 = np.c_[g, np.zeros(len(g))]
        t, kp = gt, dict(zip(KEYPOINT_NAMES, range(5)))
    elif case == "two pieces":
        v3 = np.r_[v3, v3 + [0.6, 0, 0]]
        t = np.r_[t, t + len(v)]
    elif case == "too many triangles":
        g, gt = _grid(46, 0.5)  # 2 x 45 x 45 = 4,050 triangles
        v3, t, kp = np.c_[g, np.zeros(len(g))], gt, dict(zip(KEYPOINT_NAMES, range(5)))
    elif case == "too many triangles (ply)":
        g, gt = _grid(46, 0.5)
        v3, t, kp, fmt = np.c_[g, np.zeros(len(g))], gt, dict(zip(KEYPOINT_NAMES, range(5))), "ascii"
    elif case == "keypoint missing":
        kp = {k: i for k, i in kp.items() if k != "collar"}
    elif case == "keypoint out of range":
        kp = {**kp, "collar": len(v)}
    elif case == "keypoints the same vertex":
        kp = {**kp, "left_base": kp["right_base"]}
    elif case == "no keypoints file":
        kp = None
    return v3, t, kp, fmt


@pytest.mark.parametrize(
    "case, needle",
    [
        ("not flat", "not flat: z spans 2 mm; expected at most 1 mm"),
        ("millimetres", "expected each side in metres between 0.1 and 2.0: is the file in millimetres? Scale it"),
        ("non-manifold", "non-manifold: edge [31, 42] is shared by 3 triangles; expected at most 2"),
        ("unused vertex", "vertices in no triangle, 1 of them"),
        ("duplicate vertex", "duplicate vertices, 1 of them (e.g. ids [42, 129] at the same place); merge them"),
        ("no area", "triangles of no area, 1 of them (e.g. triangle 214)"),
        ("folded", "triangles overlap across edge [0, 1] (the mesh folds over itself)"),
        ("hole", "2 boundary loops (a hole in the cloth); expected one outline"),
        ("two pieces", "2 separate pieces; expected one connected sheet"),
        ("too many triangles", "more than the limit of 4000 triangles"),
        ("too many triangles (ply)", "4050 triangles, more than the limit of 4000 triangles"),
        ("keypoint missing", "missing ['collar']; expected exactly ['collar', 'left_sleeve'"),
        ("keypoint out of range", "collar=129: expected a vertex id in [0, 128]"),
        ("keypoints the same vertex", "['left_base', 'right_base'] are the same vertex"),
        ("no keypoints file", "skirt.obj.keypoints.json': missing; a mesh garment needs it beside the mesh"),
    ],
)
def test_a_mesh_file_the_cloth_cannot_be_is_refused_naming_the_problem(tmp_path, case, needle):
    v, t, kp = skirt()
    assert len(v) == 129  # the ids in the needles
    v3, t, kp, fmt = _spoil(case, v, t, kp)
    path = tmp_path / ("skirt.obj" if fmt == "obj" else "skirt.ply")
    write_obj(path, v3, t) if fmt == "obj" else write_ply(path, v3, t, fmt)
    if kp is not None:
        write_keypoints(path, kp)
    with pytest.raises(ConfigError) as err:
        build_garment(GarmentConfig(family="mesh", mesh_path=str(path)))
    assert needle in str(err.value) and str(path) in str(err.value), str(err.value)


def test_unreadable_mesh_files_are_refused_naming_the_file_and_line(tmp_path):
    missing = tmp_path / "nothing.obj"
    with pytest.raises(ConfigError, match=r"nothing.obj': no such file"):
        load_mesh_garment(missing)
    huge = tmp_path / "huge.ply"
    with huge.open("wb") as f:
        f.truncate(65 * 2**20)  # sparse: 65 MiB on paper, nothing written
    with pytest.raises(ConfigError, match=r"huge.ply': 65 MiB, larger than the 64 MiB a mesh of at most 4000"):
        load_mesh_garment(huge)
    quad = tmp_path / "quad.obj"
    quad.write_text("v 0 0 0\nv 0.3 0 0\nv 0.3 0.3 0\nv 0 0.3 0\nf 1 2 3 4\n")
    with pytest.raises(ConfigError, match=r"line 5: a face of 4 vertices; expected triangles"):
        load_mesh_garment(quad)
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 zero\n")
    with pytest.raises(ConfigError, match=r"line 1: cannot read 'v 0 0 zero'"):
        load_mesh_garment(bad)
    v, t = _grid(3, 0.3)
    quads = tmp_path / "quads.ply"
    header = "ply\nformat binary_little_endian 1.0\nelement vertex 9\nproperty float x\nproperty float y\n"
    header += "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
    face = np.array([4], "u1").tobytes() + np.array([0, 1, 4, 3], "<i4").tobytes()
    quads.write_bytes(header.encode() + np.c_[v, np.zeros(9)].astype("<f4").tobytes() + face)
    with pytest.raises(ConfigError, match=r"face 0 has 4 vertices; expected triangles"):
        load_mesh_garment(quads)


# ---- the simulated cell builds, lays flat and sees every family ----------------------------------


@functools.cache
def _fast_cell_config() -> dict:
    from omegaconf import OmegaConf

    from collect.compose import compose

    raw = OmegaConf.to_container(compose(["cell=sim_fast"]).cell, resolve=True)
    return {k: v for k, v in raw.items() if not k.startswith("_")}


COLOURS = {
    "blue garment, pink mat (the default)": {},
    "red garment, pink mat": {"garment": {"color": "red"}},
    "blue garment, grey mat": {"physics": {"mat_color": [0.85, 0.85, 0.8]}},
    "green garment, grey mat": {"garment": {"color": "green"}, "physics": {"mat_color": [0.72, 0.72, 0.7]}},
}


@pytest.mark.parametrize("colours", list(COLOURS))
@pytest.mark.parametrize("name", [*PROCEDURAL, "mesh"])
def test_the_cell_builds_lays_flat_and_sees_every_family(tmp_path, name, colours):
    raw = {k: dict(v) for k, v in _fast_cell_config().items()}
    raw["garment"]["family"] = name
    if name == "mesh":
        v, t, kp = skirt()
        path = tmp_path / "skirt.obj"
        write_obj(path, as_file_mesh(v), t)
        write_keypoints(path, kp)
        raw["garment"]["mesh_path"] = str(path)
    for section, values in COLOURS[colours].items():
        raw[section].update(values)
    with SimCell(raw) as cell:
        assert cell.mesh.family == name and cell.model.nflexvert == len(cell.mesh.vertices)
        cell.lay_flat()
        mujoco.mj_step(cell.model, cell.data, nstep=30)  # 0.24 s of physics: laid flat, it stays as it is
        assert np.abs(cell.vertices[:, :2] - cell.mesh.vertices).max() < 1e-3
        obs = cell.observe()
        state = cell.privileged(obs.depth)
        truth = cell.true_coverage_mask()
        mask = obs.mask
        assert abs(obs.coverage - 1.0) <= 0.02 and obs.flat
        assert (mask & truth).sum() / (mask | truth).sum() > 0.97  # the colour rule finds the garment
        assert abs(int(mask.sum()) - state.true_coverage_px) <= 0.03 * state.true_coverage_px
        assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())  # all in view
        # its five keypoints are on the garment (within a pixel: corners lie on its edge), visible, in place
        near = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        for u, v in state.keypoint_pixels:
            assert near[int(round(v)), int(round(u))], (name, u, v)
        assert state.keypoint_visible.all()
        px = dict(zip(KEYPOINT_NAMES, state.keypoint_pixels))
        assert px["collar"][1] < px["left_base"][1] and px["left_sleeve"][0] < px["collar"][0] < px["right_sleeve"][0]


def test_every_family_name_is_documented_with_its_ranges():
    from pathlib import Path

    doc = (Path(__file__).parents[2] / "docs" / "garments.md").read_text()
    for name in FAMILY_NAMES:
        assert f"`{name}`" in doc, name
    for name, fam in FAMILIES.items():
        for f, (lo, hi, default) in fam.sizes.items():
            assert f"{f} {lo:g}–{hi:g} ({default:g})" in doc, (name, f)


# ---- conf/garment/: the family group and the material presets ------------------------------------


def _composed_cell(overrides: list[str]) -> dict:
    from omegaconf import OmegaConf

    from collect.compose import compose

    return OmegaConf.to_container(compose(overrides).cell, resolve=True)


def test_the_garment_group_has_every_family_and_chooses_it():
    from collect.paths import conf_dir

    files = {p.stem for p in (conf_dir() / "garment").glob("*.yaml")}
    assert files == set(FAMILY_NAMES)
    for name in PROCEDURAL:
        cell = _composed_cell(["cell=sim_fast", f"garment={name}"])
        assert cell["garment"]["family"] == name
        assert cell["garment"]["thickness"] == _fast_cell_config()["garment"]["thickness"]  # the cell's cloth kept
    with pytest.raises(Exception, match=r"family='mesh' needs the path of an OBJ or PLY file"):
        from collect.compose import make_cell

        make_cell(_composed_cell(["garment=mesh"]))


MATERIALS = ("light_cotton", "heavy_cotton", "knit", "terry")


def test_the_material_presets_set_mass_by_area_and_leave_the_default_shirt_alone():
    from collect.paths import conf_dir

    assert {p.stem for p in (conf_dir() / "garment" / "material").glob("*.yaml")} == set(MATERIALS)
    default = SimCellConfig.from_dict(_composed_cell([])).garment
    assert default.areal_density is None and default.mass == 0.1  # the calibrated shirt: its mass as before
    densities = {}
    for m in MATERIALS:
        g = SimCellConfig.from_dict(_composed_cell([f"garment/material={m}"])).garment
        densities[m] = g.areal_density
    # light cotton is the calibrated cloth's own mass per area; terry the heaviest, knit the stretchiest
    shirt_area = build_garment(GarmentConfig()).area
    assert densities["light_cotton"] * shirt_area == pytest.approx(0.1, rel=0.01)
    assert max(densities, key=densities.get) == "terry"
    knit = SimCellConfig.from_dict(_composed_cell(["garment/material=knit"])).garment
    assert knit.young < default.young


@pytest.mark.parametrize("material", MATERIALS)
def test_a_garment_of_each_material_weighs_its_density_times_its_area_and_lies_still(material):
    raw = _composed_cell(["cell=sim_fast", "garment=towel", f"garment/material={material}"])
    with SimCell({k: v for k, v in raw.items() if not k.startswith("_")}) as cell:
        density = cell.config.garment.areal_density
        assert cell.garment_mass == pytest.approx(density * cell.mesh.area)
        assert float(cell.model.body_mass[1:].sum() - cell.model.body_mass[cell.model.body("tool").id]) == (
            pytest.approx(cell.garment_mass, rel=1e-6)
        )
        cell.lay_flat()
        mujoco.mj_step(cell.model, cell.data, nstep=30)
        assert np.abs(cell.vertices[:, :2] - cell.mesh.vertices).max() < 1e-3


def test_a_bad_areal_density_is_refused():
    with pytest.raises(ConfigError, match=r"garment.areal_density=-1: expected > 0.0"):
        GarmentConfig(areal_density=-1)


# ---- the analytic policies and the demonstrators on every family --------------------------------


@pytest.mark.parametrize("name", PROCEDURAL)
def test_rand_aep_and_oracle_pick_on_every_family(name):
    """Each policy reads the family's own outline, mask and keypoints: its picks land on the garment."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from collect.compose import compose
    from collect.recording.rollout import rollout

    for policy in ("rand", "aep", "oracle"):
        cfg = compose(["cell=sim_fast", f"garment={name}", f"policy={policy}", "primitives.crumple_drops=1"])
        spec = OmegaConf.to_container(cfg, resolve=True)
        with instantiate(spec["cell"]) as cell:
            pol = instantiate(spec["policy"], cell=cell, primitives=spec["primitives"])
            steps = []
            got = rollout(
                cell,
                pol,
                np.random.default_rng(3),
                max_actions=2,
                primitive_config=spec["primitives"],
                on_step=steps.append,
            )
            assert len(steps) == got.transitions > 0, (name, policy, got.ended)
            picks = [tr for tr in steps if tr.action.pick_px is not None]
            assert picks, (name, policy, [tr.action.primitive for tr in steps])
            for tr in picks:
                near = cv2.dilate(tr.observation.mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
                u, v = np.round(tr.action.pick_px).astype(int)
                assert near[v, u], (name, policy, tr.index, (u, v))


def test_folding_is_refused_on_a_family_that_has_no_folds_and_runs_on_the_long_sleeve():
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from collect.compose import compose

    for name, ok in (("towel", False), ("shorts", False), ("longsleeve", True)):
        spec = OmegaConf.to_container(compose(["cell=sim_fast", f"garment={name}", "policy=fold_oracle"]), resolve=True)
        with instantiate(spec["cell"]) as cell:
            if ok:
                pol = instantiate(spec["policy"], cell=cell, primitives=spec["primitives"])
                assert len(pol.sequence) == 3
            else:
                with pytest.raises(Exception, match=rf"family='{name}' cannot be folded"):
                    instantiate(spec["policy"], cell=cell, primitives=spec["primitives"])
