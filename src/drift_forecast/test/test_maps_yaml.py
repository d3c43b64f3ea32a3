"""nav2 map_server YAML semantics: thresholds, negate, modes, round trips, errors."""

from pathlib import Path

import numpy as np
import pytest
from drift_forecast.maps import (
    DEMO_MAP_BOXES,
    OccupancyMap,
    default_demo_map,
    load_map_yaml,
    occupancy_from_boxes,
    save_map_yaml,
)
from hpf_common.grid import GridSpec
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

CONFIG_MAPS = Path(__file__).resolve().parents[1] / "config" / "maps"


def write_map(tmp_path, pixels, *, mode=None, negate=0, occ=0.65, free=0.196, origin=(-1.0, 2.0, 0.0),
              res=0.5, name="m.png", pil_mode=None, extra=""):
    arr = np.asarray(pixels, dtype=np.uint8)
    Image.fromarray(arr, mode=pil_mode).save(tmp_path / name)
    lines = [f"image: {name}", f"resolution: {res}", f"origin: [{origin[0]}, {origin[1]}, {origin[2]}]",
             f"negate: {negate}", f"occupied_thresh: {occ}", f"free_thresh: {free}"]
    if mode:
        lines.append(f"mode: {mode}")
    path = tmp_path / "m.yaml"
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


# one row of greys, left to right: p = (255 - v) / 255 = 0, 0.196..0.2, 0.5, 0.651, 1
GREYS = [255, 205, 204, 128, 89, 0]


def test_trinary_thresholds(tmp_path):
    m = load_map_yaml(write_map(tmp_path, [GREYS]))
    # 205 -> p = 0.19608 > 0.196 -> unknown; 89 -> p = 0.651 > 0.65 -> occupied
    assert m.data.tolist() == [[0, -1, -1, -1, 100, 100]]
    assert m.grid == GridSpec.square((-1.0, 2.0), 0.5, (1, 6))


def test_trinary_negate(tmp_path):
    m = load_map_yaml(write_map(tmp_path, [GREYS], negate=1))
    # negate: p = v / 255 -> 1, 0.804, 0.8, 0.502, 0.349, 0
    assert m.data.tolist() == [[100, 100, 100, -1, -1, 0]]


def test_negate_as_bool(tmp_path):
    m = load_map_yaml(write_map(tmp_path, [[0, 255]], negate="true"))
    assert m.data.tolist() == [[0, 100]]


def test_scale_mode_linear(tmp_path):
    m = load_map_yaml(write_map(tmp_path, [[255, 204, 166, 128, 0]], mode="scale", free=0.2, occ=0.8))
    # p = 0, 0.2, 0.349, 0.498, 1 -> 0 (p < free), rint(0/0.6*100)=0, rint(24.8)=25, rint(49.7)=50, 100
    assert m.data.tolist() == [[0, 0, 25, 50, 100]]


def test_scale_mode_alpha_is_unknown(tmp_path):
    rgba = np.zeros((1, 3, 4), dtype=np.uint8)
    rgba[..., 3] = [255, 254, 0]
    m = load_map_yaml(write_map(tmp_path, rgba, mode="scale", pil_mode="RGBA"))
    assert m.data.tolist() == [[100, -1, -1]]


def test_trinary_averages_alpha_in_like_nav2(tmp_path):
    rgba = np.zeros((1, 3, 4), dtype=np.uint8)
    rgba[0, :, :3] = [[0, 0, 0], [255, 255, 255], [255, 255, 255]]
    rgba[0, :, 3] = [255, 255, 0]
    m = load_map_yaml(write_map(tmp_path, rgba, pil_mode="RGBA"))
    # black opaque: shade 0.25 -> p 0.75 occupied; white opaque free; white transparent shade .75 -> p .25 unknown
    assert m.data.tolist() == [[100, 0, -1]]


def test_rgb_is_channel_mean(tmp_path):
    rgb = np.array([[[255, 255, 0], [0, 0, 255]]], dtype=np.uint8)  # means 170, 85
    m = load_map_yaml(write_map(tmp_path, rgb, pil_mode="RGB", free=0.2, occ=0.5, mode="trinary"))
    assert m.data.tolist() == [[-1, 100]]


def test_raw_mode(tmp_path):
    m = load_map_yaml(write_map(tmp_path, [[0, 1, 50, 100, 101, 255]], mode="raw", negate=1))
    assert m.data.tolist() == [[0, 1, 50, 100, -1, -1]]


def test_top_row_of_image_is_top_of_map(tmp_path):
    img = np.full((3, 4), 255, dtype=np.uint8)
    img[0, 3] = 0  # top-right pixel occupied
    m = load_map_yaml(write_map(tmp_path, img, res=2.0, origin=(10.0, 20.0, 0.0), name="m.pgm"))
    assert m.data[2, 3] == 100 and np.count_nonzero(m.data) == 1
    # that cell's centre is at the upper right
    assert m.grid.cell_centres()[0][2, 3] == 17.0 and m.grid.cell_centres()[1][2, 3] == 25.0


def test_bmp_and_absolute_image_path(tmp_path):
    Image.fromarray(np.array([[0, 255]], dtype=np.uint8)).save(tmp_path / "a.bmp")
    y = tmp_path / "sub" / "a.yaml"
    y.parent.mkdir()
    y.write_text(f"image: {tmp_path / 'a.bmp'}\nresolution: 1\norigin: [0, 0, 0]\nnegate: 0\n"
                 "occupied_thresh: 0.65\nfree_thresh: 0.2\n")
    assert load_map_yaml(y).data.tolist() == [[100, 0]]


@pytest.mark.parametrize("mode", ["trinary", "scale", "raw"])
def test_round_trip(tmp_path, mode):
    grid = GridSpec.square((-50.0, 25.0), 2.5, (7, 11))
    rng = np.random.default_rng(0)
    if mode == "trinary":
        data = rng.choice([-1, 0, 100], size=grid.shape)
    else:
        data = rng.integers(-1, 101, size=grid.shape)
    m = OccupancyMap(grid, data)
    y = save_map_yaml(tmp_path / "saved", m, mode=mode)
    assert y.name == "saved.yaml" and (tmp_path / ("saved.png" if mode == "scale" else "saved.pgm")).exists()
    back = load_map_yaml(y)
    assert back.grid == grid
    np.testing.assert_array_equal(back.data, m.data)
    assert not list(tmp_path.glob(".tmp-*"))


def test_trinary_save_thresholds_like_map_saver(tmp_path):
    m = OccupancyMap(GridSpec.square((0, 0), 1.0, (1, 5)), np.array([[0, 20, 21, 64, 65]]))
    back = load_map_yaml(save_map_yaml(tmp_path / "t.yaml", m))
    assert back.data.tolist() == [[0, 0, -1, -1, 100]]
    assert Image.open(tmp_path / "t.pgm").format == "PPM"


def test_boxes_and_masks():
    grid = GridSpec.square((0.0, 0.0), 10.0, (10, 10))
    m = occupancy_from_boxes(grid, [(0, 0, 30, 20), (80, 80, 100, 100)])
    # centres 5, 15, 25 lie in x 0..30; 5, 15 in y 0..20
    assert m.data[:2, :3].min() == 100 and m.data[2, 0] == 0 and m.data[0, 3] == 0
    assert np.count_nonzero(m.data) == 2 * 3 + 2 * 2
    d = m.data.copy()
    d[5, 5] = -1
    m2 = OccupancyMap(grid, d)
    assert m2.obstacle_mask()[5, 5] and not m2.obstacle_mask(unknown_is_obstacle=False)[5, 5]
    assert np.array_equal(m2.free_mask(), ~m2.obstacle_mask())
    with pytest.raises(ValueError, match="min <= max"):
        occupancy_from_boxes(grid, [(30, 0, 0, 20)])
    assert np.count_nonzero(occupancy_from_boxes(grid, []).data) == 0


def test_occupancy_map_validation():
    grid = GridSpec.square((0.0, 0.0), 1.0, (2, 2))
    with pytest.raises(ValueError, match="does not match"):
        OccupancyMap(grid, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="outside -1..100"):
        OccupancyMap(grid, np.array([[0, 101], [0, 0]]))
    with pytest.raises(ValueError, match="isotropic"):
        OccupancyMap(GridSpec((0.0, 0.0), (1.0, 2.0), (2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="2-D"):
        OccupancyMap(GridSpec((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (2, 2, 2)), np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="integers"):
        OccupancyMap(grid, np.array([[0.5, 0.0], [0.0, 0.0]]))
    assert OccupancyMap(grid, np.zeros((2, 2))).data.dtype == np.int8


def test_default_demo_map_and_shipped_files():
    m = default_demo_map()
    assert m.grid == GridSpec.square((0.0, 0.0), 5.0, (200, 200))
    occ = m.obstacle_mask()
    assert 0.05 < occ.mean() < 0.2
    for x, y in [(500.0, 500.0), (100.0, 100.0), (900.0, 900.0)]:  # vortex centre, start, goal
        i, j = m.grid.cell_index(np.array([[x, y]]))[0]
        assert not occ[i, j]
    assert len(DEMO_MAP_BOXES) >= 3
    shipped = load_map_yaml(CONFIG_MAPS / "demo.yaml")
    assert shipped.grid == m.grid
    np.testing.assert_array_equal(shipped.data, m.data)


GOOD = {"image": "m.pgm", "resolution": "1.0", "origin": "[0, 0, 0]", "negate": "0", "occupied_thresh": "0.65",
        "free_thresh": "0.2"}


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"image": None}, "'image'"),
        ({"image": "''"}, "'image'"),
        ({"image": "nope.pgm"}, "no such file"),
        ({"resolution": None}, "missing key 'resolution'"),
        ({"resolution": "-1"}, "'resolution' must be > 0"),
        ({"resolution": "abc"}, "'resolution' must be a finite number"),
        ({"origin": None}, "'origin'"),
        ({"origin": "[0, 0]"}, "'origin'"),
        ({"origin": "[0, 0, 0.5]"}, "yaw"),
        ({"origin": "[0, .nan, 0]"}, "'origin'"),
        ({"occupied_thresh": None}, "missing key 'occupied_thresh'"),
        ({"free_thresh": None}, "missing key 'free_thresh'"),
        ({"free_thresh": "0.9"}, "must be <= occupied_thresh"),
        ({"occupied_thresh": "1.5"}, "0..1"),
        ({"negate": "2"}, "'negate'"),
        ({"mode": "fancy"}, "'mode'"),
    ],
)
def test_yaml_errors_name_file_and_key(tmp_path, change, needle):
    Image.fromarray(np.zeros((2, 2), dtype=np.uint8)).save(tmp_path / "m.pgm")
    keys = {**GOOD, **change}
    text = "".join(f"{k}: {v}\n" for k, v in keys.items() if v is not None)
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=needle) as info:
        load_map_yaml(path)
    assert "bad.yaml" in str(info.value)


def test_unreadable_yaml_and_image(tmp_path, rejects_missing_and_junk):
    bad = rejects_missing_and_junk(load_map_yaml, ".yaml", b"image: [unclosed\n", "not valid YAML")
    bad.write_text("- just\n- a list\n")
    with pytest.raises(ValueError, match="mapping"):
        load_map_yaml(bad)
    (tmp_path / "broken.pgm").write_bytes(b"P5\n10 10\n255\n\x00\x01")
    bad.write_text("image: broken.pgm\nresolution: 1\norigin: [0, 0, 0]\nnegate: 0\n"
                   "occupied_thresh: 0.65\nfree_thresh: 0.2\n")
    with pytest.raises(ValueError, match="cannot read"):
        load_map_yaml(bad)


def test_save_errors(tmp_path):
    m = default_demo_map()
    with pytest.raises(ValueError, match="mode"):
        save_map_yaml(tmp_path / "a.yaml", m, mode="binary")
    with pytest.raises(ValueError, match="alpha"):
        save_map_yaml(tmp_path / "a.yaml", m, mode="scale", image_name="a.pgm")
    with pytest.raises(ValueError, match="relative"):
        save_map_yaml(tmp_path / "a.yaml", m, image_name="../a.pgm")
    with pytest.raises(ValueError, match=".pgm, .png or .bmp"):
        save_map_yaml(tmp_path / "a.yaml", m, image_name="a.jpg")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    shape=st.tuples(st.integers(1, 12), st.integers(1, 12)),
    res=st.floats(0.01, 50.0),
    origin=st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
    mode=st.sampled_from(["trinary", "scale", "raw"]),
    seed=st.integers(0, 2**31),
)
def test_map_round_trip_property(tmp_path, shape, res, origin, mode, seed):
    rng = np.random.default_rng(seed)
    values = rng.choice([-1, 0, 100], size=shape) if mode == "trinary" else rng.integers(-1, 101, size=shape)
    m = OccupancyMap(GridSpec.square(origin, res, shape), values)
    back = load_map_yaml(save_map_yaml(tmp_path / f"p{seed}_{mode}.yaml", m, mode=mode))
    np.testing.assert_array_equal(back.data, m.data)
    assert back.grid == m.grid
