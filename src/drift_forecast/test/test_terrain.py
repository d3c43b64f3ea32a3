"""3-D obstacles from height maps (image + YAML, GeoTIFF DEM) and voxel files: the floor, the ceiling, validation."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from drift_forecast.terrain import (
    HeightMap,
    VerticalLimits,
    VoxelMap,
    buildings_height_map,
    load_geotiff_dem,
    load_height_map_yaml,
    load_terrain,
    load_voxels_npz,
    save_voxels_npz,
    slope_limited,
    voxelize,
)
from hpf_common.grid import GridSpec
from PIL import Image

REPO = Path(__file__).resolve().parents[3]
MAPS = REPO / "src" / "drift_forecast" / "config" / "maps" / "terrain"

BASE_YAML = {
    "image": "h.pgm", "resolution": 10.0, "origin": [100.0, 200.0, 0.0], "min_height_m": 0.0,
    "max_height_m": 255.0, "floor_m": 0.0, "ceiling_m": 100.0,
}


def _write_yaml(folder: Path, doc: dict, name: str = "h.yaml") -> Path:
    import yaml

    path = folder / name
    path.write_text(yaml.safe_dump(doc))
    return path


def _write_grey(path: Path, pixels: np.ndarray) -> None:
    """``pixels`` in IMAGE row order (row 0 = north)."""
    Image.fromarray(pixels).save(path)


def _expected_occupancy(height: np.ndarray, floor: float, dz: float, nz: int, clearance: float = 0.0) -> np.ndarray:
    """Per-cell reference of the floor rule: layer k is ground where floor + k dz < height + clearance."""
    out = np.zeros((nz, *height.shape), dtype=bool)
    for k in range(nz):
        for i in range(height.shape[0]):
            for j in range(height.shape[1]):
                out[k, i, j] = floor + k * dz < height[i, j] + clearance
    return out


# ----------------------------------------------------------------------------------------------- height map YAML
def test_shipped_ridge_matches_its_formula_and_the_floor_rule():
    hm, limits = load_height_map_yaml(MAPS / "ridge.yaml")
    assert hm.grid == GridSpec.square((0.0, 0.0), 20.0, (48, 48))
    c = (np.arange(48) + 0.5) * 20.0
    x, y = np.meshgrid(c, c)
    crest = 180.0 - 100.0 * np.exp(-((y - 480.0) / 120.0) ** 2)
    np.testing.assert_allclose(hm.height_m, np.rint(crest * np.exp(-((x - 480.0) / 90.0) ** 2)), atol=1e-9)
    vm = voxelize(hm, limits)
    assert vm.grid.shape == (12, 48, 48) and vm.grid.spacing_m == (20.0, 20.0, 20.0)
    np.testing.assert_array_equal(vm.occupied, _expected_occupancy(hm.height_m, 0.0, 20.0, 12))
    # the col is lower than the crest further north: fewer ground layers on the ridge line at y = 480 m
    ridge_col = vm.occupied[:, :, 23].sum(axis=0)
    assert ridge_col[24] < ridge_col[2] and ridge_col.max() == 9  # 178 m: layers with bottoms 0..160 m
    assert not vm.occupied[-1].any()  # the ceiling layer is free: 240 m is a whole number of layers
    np.testing.assert_allclose(vm.ground_m, hm.height_m)


def test_shipped_urban_blocks_are_flat_topped():
    vm = load_terrain(MAPS / "urban.yaml")
    assert vm.grid.shape == (12, 48, 48)
    roofs = vm.occupied.sum(axis=0)
    for x0 in range(4, 44, 10):
        for y0 in range(4, 44, 10):
            block = roofs[y0:y0 + 6, x0:x0 + 6]
            assert block.min() == block.max() > 0  # flat roof
            assert roofs[y0 - 1, x0] == 0 and roofs[y0, x0 - 1] == 0  # streets are free down to the ground
    assert set(np.unique(roofs)) == {0, 3, 5, 6, 9}  # 30, 45, 60, 90 m roofs: ceil(h / 10) layers


def test_image_orientation_origin_and_16_bit_scale(tmp_path):
    pixels = np.zeros((4, 5), dtype=np.uint16)
    pixels[0, 0] = 65535  # image top-left = north-west
    pixels[3, 4] = 32768  # image bottom-right = south-east
    _write_grey(tmp_path / "h.png", pixels)
    path = _write_yaml(tmp_path, {**BASE_YAML, "image": "h.png", "min_height_m": -10.0, "max_height_m": 90.0})
    hm, limits = load_height_map_yaml(path)
    assert hm.grid.origin == (100.0, 200.0) and hm.grid.shape == (4, 5)
    assert hm.height_m[3, 0] == pytest.approx(90.0)  # row 3 = north
    assert hm.height_m[0, 4] == pytest.approx(-10.0 + 100.0 * 32768 / 65535)
    assert hm.height_m[1, 1] == pytest.approx(-10.0)
    assert limits == VerticalLimits(0.0, 100.0, None, 0.0)


def test_negate_clearance_and_default_vertical_resolution(tmp_path):
    _write_grey(tmp_path / "h.pgm", np.array([[255, 0], [128, 0]], dtype=np.uint8))
    doc = {**BASE_YAML, "negate": 1, "max_height_m": 51.0, "clearance_m": 5.0}
    vm = load_terrain(_write_yaml(tmp_path, doc))
    assert vm.grid.spacing_m == (10.0, 10.0, 10.0) and vm.grid.shape == (10, 2, 2)
    # negate: pixel 255 -> 0 m, 128 -> 25.4 m, 0 -> 51 m; the clearance of 5 m lifts each: 1, 4 and 6 layers
    # (layer bottoms 0, 10, 20, ... below 5, 30.4 and 56 m); map row 0 = the image's bottom row
    np.testing.assert_array_equal(vm.occupied.sum(axis=0), [[4, 6], [1, 6]])
    assert vm.occupied[:6, 0, 1].all() and not vm.occupied[6:, 0, 1].any()


@pytest.mark.parametrize(
    "case, heights, limits, column_counts",
    [
        # ceiling 95 m at 10 m layers: 10 layers, the top one reaches 100 m > 95 m and is blocked everywhere
        ("partial top layer", [[0.0, 40.0]], VerticalLimits(0.0, 95.0, 10.0), [[1, 5]]),
        ("terrain above the ceiling fills the column", [[0.0, 500.0]], VerticalLimits(0.0, 100.0, 10.0), [[0, 10]]),
        ("unknown column (+inf) is fully occupied", [[np.inf, 10.0]], VerticalLimits(0.0, 100.0, 10.0), [[10, 1]]),
        ("terrain below the floor: the grid bottom is the wall", [[-50.0, 0.0]], VerticalLimits(0.0, 50.0, 10.0),
         [[0, 0]]),
        ("a grazing ground counts as ground (conservative)", [[10.001, 10.0]], VerticalLimits(0.0, 50.0, 10.0),
         [[2, 1]]),
        ("anisotropic layers", [[25.0, 5.0]], VerticalLimits(0.0, 50.0, 5.0), [[5, 1]]),
    ],
)
def test_floor_and_ceiling_rules(case, heights, limits, column_counts):
    grid = GridSpec.square((0.0, 0.0), 10.0, (len(heights), len(heights[0])))
    vm = voxelize(HeightMap(grid, np.asarray(heights)), limits)
    np.testing.assert_array_equal(vm.occupied.sum(axis=0), column_counts, err_msg=case)
    assert vm.grid.upper[2] >= limits.ceiling_m and vm.grid.origin[2] == limits.floor_m


def test_buildings_height_map_overlaps_take_the_higher_roof():
    grid = GridSpec.square((0.0, 0.0), 10.0, (10, 10))
    hm = buildings_height_map(grid, [(0, 0, 40, 40, 45.0), (30, 30, 60, 60, 20.0)], ground_m=5.0)
    assert hm.height_m[0, 0] == 45.0 and hm.height_m[3, 3] == 45.0 and hm.height_m[5, 5] == 20.0
    assert hm.height_m[9, 9] == 5.0
    vm = voxelize(hm, VerticalLimits(0.0, 100.0))
    assert vm.occupied[:, 0, 0].sum() == 5 and vm.occupied[:, 9, 9].sum() == 1
    with pytest.raises(ValueError, match="min <= max"):
        buildings_height_map(grid, [(50, 0, 40, 40, 45.0)])
    with pytest.raises(ValueError, match="finite"):
        buildings_height_map(grid, [(0, 0, 40, 40, np.nan)])


def _cone_envelope(h: np.ndarray, res: float, grade: float) -> np.ndarray:
    """Brute force: max over all columns q of h(q) - grade |p - q| (Euclidean)."""
    ny, nx = h.shape
    yy, xx = np.mgrid[0:ny, 0:nx]
    pts = np.stack([yy.ravel(), xx.ravel()], axis=1) * res
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    return np.max(h.ravel()[None] - grade * dist, axis=1).reshape(h.shape)


def test_slope_envelope_bounds_the_grade_and_is_the_cone_envelope_within_chamfer_error():
    rng = np.random.default_rng(5)
    grid = GridSpec.square((0.0, 0.0), 10.0, (18, 21))
    h = np.zeros(grid.shape)
    h[rng.integers(0, 18, 6), rng.integers(0, 21, 6)] = rng.uniform(20.0, 80.0, 6)  # spires: worst case
    h += buildings_height_map(grid, [(50, 50, 90, 120, 40.0)]).height_m
    grade = np.tan(np.radians(15.0))
    env = slope_limited(HeightMap(grid, h), grade).height_m
    assert np.all(env >= h)
    # slope between EVERY pair of columns <= grade (Euclidean), so a surface-following climb is flyable
    yy, xx = np.mgrid[0:18, 0:21]
    pts = np.stack([yy.ravel(), xx.ravel()], axis=1) * 10.0
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    rise = np.abs(env.ravel()[:, None] - env.ravel()[None])
    assert np.all(rise <= grade * dist + 1e-9)
    # and it is no higher than needed beyond the 16-neighbour chamfer's 2.7 %
    assert np.all(env >= _cone_envelope(h, 10.0, grade) - 1e-9)
    assert np.all(env <= _cone_envelope(h, 10.0, grade / 1.0274863) + 1e-9)


def test_slope_envelope_keeps_unknown_columns_and_checks_its_grade():
    grid = GridSpec.square((0.0, 0.0), 10.0, (3, 4))
    h = np.zeros(grid.shape)
    h[1, 1] = np.inf
    h[1, 3] = 20.0
    env = slope_limited(HeightMap(grid, h), 1.0).height_m
    assert env[1, 1] == np.inf and np.isfinite(env[0, 0]) and env[1, 2] == pytest.approx(20.0 - 10.0 / 1.0274863)
    for bad in (0.0, -1.0, np.nan, True):
        with pytest.raises(ValueError, match="max_grade"):
            slope_limited(HeightMap(grid, h), bad)


@pytest.mark.parametrize(
    "change, needle",
    [
        ({"ceilling_m": 100.0}, r"unknown key\(s\) \['ceilling_m'\]"),
        ({"occupied_thresh": 0.65}, "unknown key"),
        ({"floor_m": "abc"}, "'floor_m' must be a finite number"),
        ({"ceiling_m": float("nan")}, "'ceiling_m' must be a finite number"),
        ({"ceiling_m": -5.0}, "must be above floor_m"),
        ({"ceiling_m": 10.0}, "need at least 2"),
        ({"resolution": 0.0}, "'resolution' must be > 0"),
        ({"origin": [0.0, 0.0, 0.5]}, "yaw"),
        ({"origin": [0.0, 0.0]}, r"\[x, y, yaw\]"),
        ({"max_height_m": -1.0}, "must be >= min_height_m"),
        ({"negate": 2}, "'negate'"),
        ({"clearance_m": -1.0}, "clearance_m must be >= 0"),
        ({"vertical_resolution_m": -1.0}, "'vertical_resolution_m' must be > 0"),
        ({"image": "nothere.pgm"}, "no such file"),
        ({"image": "h.bmp"}, "must end in"),
        ({"image": "rgb.png"}, "8- or 16-bit grey"),
        ({"image": "dem.tif", "min_height_m": 0.0}, "is for images"),
    ],
)
def test_yaml_errors_name_the_key(tmp_path, change, needle):
    _write_grey(tmp_path / "h.pgm", np.zeros((3, 3), dtype=np.uint8))
    Image.fromarray(np.zeros((3, 3, 3), dtype=np.uint8)).save(tmp_path / "rgb.png")
    path = _write_yaml(tmp_path, {**BASE_YAML, **change})
    with pytest.raises(ValueError, match=needle) as info:
        load_terrain(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("missing", ["image", "resolution", "origin", "min_height_m", "max_height_m", "floor_m",
                                     "ceiling_m"])
def test_yaml_missing_keys(tmp_path, missing):
    _write_grey(tmp_path / "h.pgm", np.zeros((3, 3), dtype=np.uint8))
    doc = {k: v for k, v in BASE_YAML.items() if k != missing}
    with pytest.raises(ValueError, match=f"'{missing}'"):
        load_height_map_yaml(_write_yaml(tmp_path, doc))


def test_height_map_and_voxel_map_validation():
    grid = GridSpec.square((0.0, 0.0), 1.0, (2, 2))
    with pytest.raises(ValueError, match="NaN or -inf"):
        HeightMap(grid, np.array([[0.0, np.nan], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="NaN or -inf"):
        HeightMap(grid, np.array([[0.0, -np.inf], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        HeightMap(grid, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="square cells"):
        HeightMap(GridSpec((0.0, 0.0), (1.0, 2.0), (2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="2-D grid"):
        HeightMap(GridSpec.square((0.0, 0.0, 0.0), 1.0, (2, 2, 2)), np.zeros((2, 2, 2)))
    grid3 = GridSpec.square((0.0, 0.0, 0.0), 1.0, (2, 2, 2))
    with pytest.raises(ValueError, match="boolean"):
        VoxelMap(grid3, np.zeros((2, 2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="ground_m shape"):
        VoxelMap(grid3, np.zeros((2, 2, 2), dtype=bool), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="VerticalLimits"):
        voxelize(HeightMap(grid, np.zeros((2, 2))), (0.0, 10.0))  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------- voxel .npz
def test_voxel_npz_round_trip_and_derived_ground(tmp_path):
    grid = GridSpec((10.0, 20.0, 100.0), (5.0, 5.0, 2.5), (4, 3, 2))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[:2, 0, 0] = True  # ground 2 layers up
    occ[3, 1, 1] = True  # an overhang: not ground
    path = save_voxels_npz(tmp_path / "v.npz", VoxelMap.from_occupied(grid, occ))
    vm = load_voxels_npz(path)
    assert vm.grid == grid
    np.testing.assert_array_equal(vm.occupied, occ)
    assert vm.ground_m[0, 0] == 105.0 and vm.ground_m[1, 1] == 100.0
    assert load_terrain(path).grid == grid
    np.savez(tmp_path / "scalar.npz", occupied=occ.astype(np.uint8), origin=[0, 0, 0], resolution=2.0)
    assert load_voxels_npz(tmp_path / "scalar.npz").grid.spacing_m == (2.0, 2.0, 2.0)


@pytest.mark.parametrize(
    "arrays, needle",
    [
        ({"origin": [0, 0, 0], "resolution": 1.0}, r"missing array\(s\) \['occupied'\]"),
        ({"occupied": np.zeros((2, 2), bool), "origin": [0, 0, 0], "resolution": 1.0}, "must be 3-D"),
        ({"occupied": np.zeros((1, 2, 2), bool), "origin": [0, 0, 0], "resolution": 1.0}, "at least 2 layers"),
        ({"occupied": np.full((2, 2, 2), 2), "origin": [0, 0, 0], "resolution": 1.0}, "must be boolean"),
        ({"occupied": np.zeros((2, 2, 2)), "origin": [0, 0, 0], "resolution": 1.0}, "must be boolean"),
        ({"occupied": np.zeros((2, 2, 2), bool), "origin": [0, np.nan, 0], "resolution": 1.0}, "'origin'"),
        ({"occupied": np.zeros((2, 2, 2), bool), "origin": [0, 0], "resolution": 1.0}, "'origin'"),
        ({"occupied": np.zeros((2, 2, 2), bool), "origin": [0, 0, 0], "resolution": [1.0, 0.0, 1.0]}, "'resolution'"),
        ({"occupied": np.zeros((2, 2, 2), bool), "origin": [0, 0, 0], "resolution": 1.0, "w": 1}, "unexpected"),
    ],
)
def test_voxel_npz_errors(tmp_path, arrays, needle):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match=needle):
        load_voxels_npz(path)


def test_terrain_file_kinds(tmp_path):
    with pytest.raises(ValueError, match="expected a height map YAML"):
        load_terrain(tmp_path / "dem.tif")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        load_voxels_npz(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="no such file"):
        load_voxels_npz(tmp_path / "none.npz")


# ----------------------------------------------------------------------------------------------- GeoTIFF DEM
def _geotiff(path: Path, heights_image_rows: np.ndarray, *, tie=(0.0, 0.0, 0.0, 500000.0, 4650000.0, 0.0),
             scale=(30.0, 30.0, 0.0), model=1, raster=1, nodata: str | None = "-9999", units=9001) -> Path:
    tifffile = pytest.importorskip("tifffile", reason="tifffile is not installed (pip install tifffile)")
    keys = [1, 1, 0, 4, 1024, 0, 1, model, 1025, 0, 1, raster, 3072, 0, 1, 32633, 3076, 0, 1, units]
    extratags = [(33550, "d", 3, scale, True), (33922, "d", 6, tie, True), (34735, "H", len(keys), keys, True)]
    if nodata is not None:
        extratags.append((42113, "s", 0, nodata, True))
    tifffile.imwrite(path, heights_image_rows.astype(np.float32), extratags=extratags)
    return path


def test_geotiff_dem_georeferencing_orientation_and_nodata(tmp_path):
    img = np.array([[100.0, 110.0, 120.0], [0.0, -9999.0, 20.0]])  # image row 0 = north
    dem = load_geotiff_dem(_geotiff(tmp_path / "dem.tif", img))
    # PixelIsArea: the tie point is the north-west corner of pixel (0, 0)
    assert dem.grid.origin == pytest.approx((500000.0, 4650000.0 - 2 * 30.0)) and dem.grid.shape == (2, 3)
    assert dem.grid.resolution_m == 30.0
    np.testing.assert_array_equal(dem.height_m, [[0.0, np.inf, 20.0], [100.0, 110.0, 120.0]])
    vm = voxelize(dem, VerticalLimits(0.0, 150.0))
    assert vm.occupied[:, 0, 1].all()  # no-data column: unknown = occupied
    assert vm.occupied[:, 1, 2].sum() == 4  # 120 m at 30 m layers
    # PixelIsPoint: the tie point is the CENTRE of pixel (0, 0): the corner moves half a pixel west and north
    point = load_geotiff_dem(_geotiff(tmp_path / "pt.tif", img, raster=2))
    assert point.grid.origin == pytest.approx((500000.0 - 15.0, 4650000.0 + 15.0 - 60.0))
    # in a YAML: origin re-anchors the DEM in the map frame; resolution may be repeated but must agree
    path = _write_yaml(tmp_path, {"image": "dem.tif", "origin": [0.0, 0.0, 0.0], "resolution": 30.0, "floor_m": 0.0,
                                  "ceiling_m": 150.0})
    vm2 = load_terrain(path)
    assert vm2.grid.origin == (0.0, 0.0, 0.0)
    np.testing.assert_array_equal(vm2.occupied, vm.occupied)
    bad = _write_yaml(tmp_path, {"image": "dem.tif", "resolution": 10.0, "floor_m": 0.0, "ceiling_m": 150.0}, "b.yaml")
    with pytest.raises(ValueError, match="differs from the GeoTIFF"):
        load_terrain(bad)


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"model": 2}, "geographic"),
        ({"scale": (30.0, 20.0, 0.0)}, "square"),
        ({"units": 9002}, "not metres"),
        ({"nodata": None}, "non-finite heights"),
        ({"tie": (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 0.0)}, "tie points"),
    ],
)
def test_geotiff_errors(tmp_path, kw, needle):
    img = np.array([[1.0, 2.0], [3.0, np.nan if kw.get("nodata", "x") is None else 4.0]])
    tie = kw.pop("tie", (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    if len(tie) > 6:
        tifffile = pytest.importorskip("tifffile", reason="tifffile is not installed (pip install tifffile)")
        keys = [1, 1, 0, 1, 1024, 0, 1, 1]
        tifffile.imwrite(tmp_path / "d.tif", img.astype(np.float32),
                         extratags=[(33550, "d", 3, (1.0, 1.0, 0.0), True), (33922, "d", len(tie), tie, True),
                                    (34735, "H", len(keys), keys, True)])
        path = tmp_path / "d.tif"
    else:
        path = _geotiff(tmp_path / "d.tif", img, tie=tie, **kw)
    with pytest.raises(ValueError, match=needle):
        load_geotiff_dem(path)


def test_geotiff_without_tifffile_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "tifffile", None)  # import tifffile -> ImportError
    with pytest.raises(ValueError, match="needs the 'tifffile' package"):
        load_geotiff_dem(tmp_path / "dem.tif")


def test_terrain_and_wind_profile_import_without_rclpy(imports_without_rclpy):
    imports_without_rclpy("drift_forecast.terrain", "drift_forecast.wind_profile")
