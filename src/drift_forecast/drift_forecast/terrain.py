"""3-D obstacles from the files a user has: a height map (image + YAML, or a GeoTIFF DEM) or a voxel ``.npz``.

Every source ends as a :class:`hpf_common.workspace.VoxelMap`: a 3-D occupancy on a regular grid (array order
``(z, y, x)``, row index = y, origin = the lower-left-bottom CORNER of cell (0, 0, 0), DESIGN.md section 4) with

- a floor: a cell whose bottom lies below the terrain surface (plus ``clearance_m``) is ground, occupied
  (conservative: a cell that the ground only grazes counts as ground); the grid's bottom face at ``floor_m``
  is a wall as well, so set ``floor_m`` at or below the lowest terrain;
- a ceiling: the grid ends at ``ceiling_m`` (beyond the grid is a wall for the planner); a top layer that
  reaches above ``ceiling_m`` (when ``ceiling_m - floor_m`` is not a whole number of layers) is occupied.

Buildings are a height map with flat-topped blocks (:func:`buildings_height_map`). :func:`slope_limited` inflates a
height map to a slope a climb-limited vehicle can follow (docs/three_d.md).

Height map YAML (nav2 map YAML style; ``image`` relative to the YAML's folder)::

    image: ridge.pgm            # .pgm / .png (8- or 16-bit grey) or .tif / .tiff (GeoTIFF DEM)
    resolution: 20.0            # m per pixel (image only; a GeoTIFF carries its own)
    origin: [0.0, 0.0, 0.0]     # x, y of the image's lower-left corner, yaw (must be 0)
    min_height_m: 0.0           # terrain height of pixel value 0 (image only)
    max_height_m: 300.0         # terrain height of full scale: 255 (8-bit) or 65535 (16-bit)
    negate: 0                   # optional, image only: 1 = pixel 0 is max_height_m
    floor_m: 0.0                # bottom of the 3-D grid, m above datum
    ceiling_m: 400.0            # top of the 3-D grid, m above datum
    vertical_resolution_m: 20.0 # optional, default = resolution (the solver wants cubic cells)
    clearance_m: 0.0            # optional: ground cells extend this far above the terrain

Pixel value ``p`` maps linearly: ``height = min_height_m + p / full_scale * (max_height_m - min_height_m)``
(``negate``: ``p`` -> ``full_scale - p``); a PGM with another ``maxval`` is rescaled to full scale by the reader,
so its ``maxval`` means ``max_height_m``. The image's top row is the map's north edge (cell row 0 = the image's
bottom row), as in nav2. Heights are metres above the vertical datum of ``floor_m``/``ceiling_m``.

GeoTIFF DEM (needs ``tifffile``, imported on first use): one band of heights in metres, a projected CRS in
metres (``GTModelTypeGeoKey`` 1; geographic DEMs must be reprojected first, e.g. ``gdalwarp -t_srs EPSG:32633``),
square pixels (``ModelPixelScaleTag``) anchored by one ``ModelTiepointTag`` (``PixelIsArea`` or ``PixelIsPoint``),
no rotation (``ModelTransformationTag`` is refused). Cells equal to ``GDAL_NODATA`` (or NaN when that is the
declared no-data value) are unknown and become fully occupied columns (DESIGN.md: unknown is an obstacle).
The map origin is the DEM's lower-left corner in its CRS unless the YAML gives ``origin``.

Voxel ``.npz``: ``occupied`` (bool or 0/1 integers, shape ``(nz, ny, nx)``), ``origin`` (3 floats, the corner,
m), ``resolution`` (one float, or 3 floats ``(dx, dy, dz)``, m).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.slope_envelope import slope_envelope
from hpf_common.workspace import VoxelMap

from .maps import _as_number, _read_yaml, checked_boxes, yaml_image_path

__all__ = [
    "HeightMap",
    "VerticalLimits",
    "HEIGHT_MAP_KEYS",
    "buildings_height_map",
    "load_geotiff_dem",
    "load_height_map_yaml",
    "load_terrain",
    "load_voxels_npz",
    "save_voxels_npz",
    "slope_limited",
    "voxelize",
]

_LOG = logging.getLogger(__name__)

#: Keys a height map YAML may hold (anything else is refused, so that a typo does not pass silently).
HEIGHT_MAP_KEYS = (
    "image", "resolution", "origin", "min_height_m", "max_height_m", "negate", "floor_m", "ceiling_m",
    "vertical_resolution_m", "clearance_m",
)
_IMAGE_SUFFIXES = (".pgm", ".png")
_GEOTIFF_SUFFIXES = (".tif", ".tiff")
#: Tolerance on "a whole number of layers", as a fraction of a layer.
_LAYER_RTOL = 1e-6

# GeoTIFF tags and keys (GeoTIFF 1.1, OGC 19-008r4)
_TAG_PIXEL_SCALE = 33550
_TAG_TIEPOINT = 33922
_TAG_TRANSFORMATION = 34264
_TAG_GEOKEYS = 34735
_TAG_GDAL_NODATA = 42113
_KEY_MODEL_TYPE = 1024  # 1 projected, 2 geographic, 3 geocentric
_KEY_RASTER_TYPE = 1025  # 1 PixelIsArea, 2 PixelIsPoint
_KEY_LINEAR_UNITS = 3076  # 9001 metre
_KEY_VERTICAL_UNITS = 4099  # 9001 metre
_METRE = 9001


@dataclass(frozen=True, eq=False)
class HeightMap:
    """Terrain (or building) top heights on a 2-D grid.

    Parameters
    ----------
    grid : GridSpec
        2-D, isotropic; ``origin`` = lower-left corner of cell (0, 0), row 0 = south.
    height_m : ndarray
        ``(ny, nx)`` float64, m above datum. ``+inf`` marks an unknown column (occupied from floor to ceiling);
        NaN and ``-inf`` are refused.
    """

    grid: GridSpec
    height_m: np.ndarray

    def __post_init__(self) -> None:
        if self.grid.ndim != 2:
            raise ValueError(f"a height map needs a 2-D grid, got shape {self.grid.shape}")
        try:
            _ = self.grid.resolution_m
        except ValueError as exc:
            raise ValueError(f"height map grid must have square cells: {exc}") from None
        h = np.array(self.height_m, dtype=np.float64)
        if h.shape != self.grid.shape:
            raise ValueError(f"height_m shape {h.shape} does not match grid shape {self.grid.shape}")
        bad = np.isnan(h) | (h == -np.inf)
        if np.any(bad):
            r, c = np.argwhere(bad)[0]
            raise ValueError(f"height_m has {int(bad.sum())} NaN or -inf values (first at row {r}, col {c});"
                             " use +inf for unknown columns")
        h.setflags(write=False)
        object.__setattr__(self, "height_m", h)


@dataclass(frozen=True)
class VerticalLimits:
    """The vertical extent of the voxel grid.

    Parameters
    ----------
    floor_m, ceiling_m : float
        Bottom and top of the grid, m above datum, ``floor_m < ceiling_m``.
    vertical_resolution_m : float or None
        Layer thickness, m (> 0); None = the horizontal resolution (cubic cells).
    clearance_m : float
        Ground cells reach this far above the terrain surface, m (>= 0).
    """

    floor_m: float
    ceiling_m: float
    vertical_resolution_m: float | None = None
    clearance_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("floor_m", "ceiling_m", "clearance_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer) \
                    or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if not self.ceiling_m > self.floor_m:
            raise ValueError(f"ceiling_m {self.ceiling_m!r} must be above floor_m {self.floor_m!r}")
        if self.clearance_m < 0:
            raise ValueError(f"clearance_m must be >= 0, got {self.clearance_m!r}")
        dz = self.vertical_resolution_m
        if dz is not None and (isinstance(dz, bool) or not isinstance(dz, int | float | np.floating | np.integer)
                               or not math.isfinite(dz) or dz <= 0):
            raise ValueError(f"vertical_resolution_m must be a finite number > 0 or None, got {dz!r}")


# ---------------------------------------------------------------------------------------------- building blocks
def voxelize(height_map: HeightMap, limits: VerticalLimits) -> VoxelMap:
    """The 3-D occupancy of a height map between a floor and a ceiling.

    Layer k spans ``[floor + k dz, floor + (k + 1) dz]``; it is ground in a column when its bottom lies below
    ``height + clearance_m`` there, and blocked when its top reaches above ``ceiling_m`` (only possible in the top
    layer, when the extent is not a whole number of layers). A column above the ceiling is fully occupied.

    Raises
    ------
    ValueError
        Fewer than 2 layers, or arguments of the wrong type.
    """
    if not isinstance(height_map, HeightMap):
        raise ValueError(f"height_map must be a HeightMap, got {type(height_map).__name__}")
    if not isinstance(limits, VerticalLimits):
        raise ValueError(f"limits must be VerticalLimits, got {type(limits).__name__}")
    h = height_map.grid.resolution_m
    dz = float(limits.vertical_resolution_m) if limits.vertical_resolution_m is not None else h
    extent = float(limits.ceiling_m) - float(limits.floor_m)
    nz = max(1, math.ceil(extent / dz - _LAYER_RTOL))
    if nz < 2:
        raise ValueError(f"floor_m {limits.floor_m} .. ceiling_m {limits.ceiling_m} holds {nz} layer of"
                         f" vertical_resolution_m {dz}; need at least 2")
    bottoms = float(limits.floor_m) + dz * np.arange(nz)
    surface = height_map.height_m + float(limits.clearance_m)
    occupied = bottoms[:, None, None] < surface[None]
    over = bottoms + dz > float(limits.ceiling_m) + _LAYER_RTOL * dz
    occupied[over] = True
    grid = GridSpec((*height_map.grid.origin, float(limits.floor_m)), (h, h, dz), (nz, *height_map.grid.shape))
    ground = np.clip(height_map.height_m, limits.floor_m, grid.upper[2])
    return VoxelMap(grid, occupied, ground)


def slope_limited(height_map: HeightMap, max_grade: float) -> HeightMap:
    """The lowest surface at or above the terrain whose slope nowhere exceeds ``max_grade`` (dz/dxy).

    ``h'(p) = max_q (h(q) - g |p - q|)``, the upper envelope of cones of slope g on every column: an inflation of
    the terrain so that a path that follows its surface never climbs or descends more steeply than a vehicle of
    flight-path angle ``atan(max_grade)`` can (fixed-wing climb limit, docs/three_d.md). Computed by relaxation
    over the 16-neighbour stencil (offsets (1, 0), (1, 1), (2, 1) and their symmetries, exact lengths), whose
    chamfer distance overestimates the Euclidean one by at most ``CHAMFER_16_MAX_RATIO`` (2.7 %); the cone slope is
    ``max_grade / CHAMFER_16_MAX_RATIO``, so the result's slope is <= ``max_grade`` in every direction (and up to
    2.7 % gentler than needed along the axes). Unknown columns (+inf) stay unknown and do not spread.
    :func:`hpf_common.slope_envelope.slope_envelope` on the map's heights (the planner's climb limit uses it too).

    Raises
    ------
    ValueError
        ``max_grade`` not a finite number > 0.
    """
    return HeightMap(height_map.grid, slope_envelope(height_map.height_m, height_map.grid.resolution_m, max_grade))


def buildings_height_map(
    grid: GridSpec, buildings: Sequence[Sequence[float]], *, ground_m: float | np.ndarray = 0.0
) -> HeightMap:
    """A height map of flat-topped blocks on a ground surface.

    Parameters
    ----------
    grid : GridSpec
        2-D isotropic grid.
    buildings : sequence of (xmin, ymin, xmax, ymax, top_m)
        Axis-aligned footprints in world metres and their roof heights above datum; a cell belongs to a block
        when its centre lies inside the closed footprint. Overlapping blocks take the higher roof.
    ground_m : float or ndarray
        The ground height, a number or ``(ny, nx)``.

    Raises
    ------
    ValueError
        On a block that is not 5 finite numbers with min <= max.
    """
    arr = checked_boxes(buildings, "buildings", "(xmin, ymin, xmax, ymax, top_m)")
    height = np.broadcast_to(np.asarray(ground_m, dtype=np.float64), grid.shape).copy()
    x, y = grid.cell_centres()
    for xmin, ymin, xmax, ymax, top in arr:
        inside = (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)
        height[inside] = np.maximum(height[inside], top)
    return HeightMap(grid, height)


# ---------------------------------------------------------------------------------------------- readers
def load_terrain(path: str | os.PathLike[str]) -> VoxelMap:
    """A voxel map from a height map YAML (``.yaml``/``.yml``) or a voxel file (``.npz``).

    Raises
    ------
    ValueError
        Naming the file: unknown suffix, and whatever the reader refuses.
    """
    p = Path(path).expanduser()
    suffix = p.suffix.lower()
    if suffix in (".yaml", ".yml"):
        height_map, limits = load_height_map_yaml(p)
        try:
            return voxelize(height_map, limits)
        except ValueError as exc:
            raise ValueError(f"height map YAML {p}: {exc}") from None
    if suffix == ".npz":
        return load_voxels_npz(p)
    raise ValueError(f"terrain file {p}: expected a height map YAML (.yaml) or voxels (.npz), got {p.suffix!r}")


def load_height_map_yaml(path: str | os.PathLike[str]) -> tuple[HeightMap, VerticalLimits]:
    """Read a height map YAML (keys in the module docstring) and its image or GeoTIFF.

    Raises
    ------
    ValueError
        Naming the file and the key: unknown or missing keys, keys that do not belong to the image kind,
        non-finite or out-of-range numbers, yaw != 0, an unreadable or non-grey image.
    """
    p = Path(path).expanduser()
    doc = _read_yaml(p)
    unknown = sorted(set(doc) - set(HEIGHT_MAP_KEYS))
    if unknown:
        raise ValueError(f"height map YAML {p}: unknown key(s) {unknown}; allowed: {', '.join(HEIGHT_MAP_KEYS)}")
    image_path = yaml_image_path(doc, p, "height map YAML")
    suffix = image_path.suffix.lower()
    limits = _limits(doc, p)
    origin = _origin(doc, p) if "origin" in doc else None
    if suffix in _GEOTIFF_SUFFIXES:
        for key in ("min_height_m", "max_height_m", "negate"):
            if key in doc:
                raise ValueError(f"height map YAML {p}: key {key!r} is for images; a GeoTIFF holds metres")
        dem = load_geotiff_dem(image_path)
        if "resolution" in doc:
            res = _positive(doc, "resolution", p)
            if abs(res - dem.grid.resolution_m) > 1e-6 * res:
                raise ValueError(f"height map YAML {p}: key 'resolution' {res} differs from the GeoTIFF's pixel size"
                                 f" {dem.grid.resolution_m}; leave it out")
        if origin is not None:
            dem = HeightMap(GridSpec(origin, dem.grid.spacing_m, dem.grid.shape), dem.height_m)
        return dem, limits
    if suffix not in _IMAGE_SUFFIXES:
        raise ValueError(f"height map YAML {p}: key 'image' must end in .pgm, .png, .tif or .tiff,"
                         f" got {doc.get('image')!r}")
    for key in ("resolution", "origin", "min_height_m", "max_height_m"):
        if key not in doc:
            raise ValueError(f"height map YAML {p}: missing key {key!r}")
    res = _positive(doc, "resolution", p)
    low = _finite(doc, "min_height_m", p)
    high = _finite(doc, "max_height_m", p)
    if not high >= low:
        raise ValueError(f"height map YAML {p}: max_height_m {high} must be >= min_height_m {low}")
    negate_raw = doc.get("negate", 0)
    if isinstance(negate_raw, bool) or (isinstance(negate_raw, int) and negate_raw in (0, 1)):
        negate = bool(negate_raw)
    else:
        raise ValueError(f"height map YAML {p}: key 'negate' must be 0, 1, true or false, got {negate_raw!r}")
    fraction = _read_grey(image_path, p)
    if negate:
        fraction = 1.0 - fraction
    heights = low + fraction * (high - low)
    assert origin is not None
    return HeightMap(GridSpec.square(origin, res, heights.shape), heights), limits


def load_voxels_npz(path: str | os.PathLike[str]) -> VoxelMap:
    """Read a voxel ``.npz`` (``occupied`` (nz, ny, nx), ``origin`` (3,), ``resolution`` (1 or 3 values)).

    Raises
    ------
    ValueError
        Naming the file and the array: missing or unexpected arrays, wrong shapes, non-boolean occupancy,
        non-finite origin, resolution not > 0.
    """
    p = Path(path).expanduser()
    try:
        with np.load(p, allow_pickle=False) as f:
            arrays = {k: np.asarray(f[k]) for k in f.files}
    except FileNotFoundError:
        raise ValueError(f"voxel file {p}: no such file") from None
    except (OSError, ValueError) as exc:
        raise ValueError(f"voxel file {p}: not a readable .npz ({exc})") from None
    missing = [k for k in ("occupied", "origin", "resolution") if k not in arrays]
    if missing:
        raise ValueError(f"voxel file {p}: missing array(s) {missing} (has {sorted(arrays)})")
    extra = sorted(set(arrays) - {"occupied", "origin", "resolution"})
    if extra:
        raise ValueError(f"voxel file {p}: unexpected array(s) {extra}")
    occ = arrays["occupied"]
    if occ.ndim != 3 or min(occ.shape) < 1:
        raise ValueError(f"voxel file {p}: 'occupied' must be 3-D (nz, ny, nx), got shape {occ.shape}")
    if occ.dtype != np.bool_:
        if not np.issubdtype(occ.dtype, np.integer) or not np.all((occ == 0) | (occ == 1)):
            raise ValueError(f"voxel file {p}: 'occupied' must be boolean (or 0/1 integers), got dtype {occ.dtype}")
        occ = occ.astype(bool)
    if occ.shape[0] < 2:
        raise ValueError(f"voxel file {p}: 'occupied' needs at least 2 layers, got shape {occ.shape}")
    origin = arrays["origin"].astype(np.float64).ravel()
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise ValueError(f"voxel file {p}: 'origin' must be 3 finite numbers (x, y, z), got {arrays['origin']!r}")
    res = arrays["resolution"].astype(np.float64).ravel()
    if res.size == 1:
        res = np.repeat(res, 3)
    if res.shape != (3,) or not np.all(np.isfinite(res)) or np.any(res <= 0):
        raise ValueError(f"voxel file {p}: 'resolution' must be 1 or 3 finite numbers > 0,"
                         f" got {arrays['resolution']!r}")
    grid = GridSpec(tuple(origin), tuple(res), occ.shape)
    return VoxelMap.from_occupied(grid, occ)


def save_voxels_npz(path: str | os.PathLike[str], voxels: VoxelMap) -> Path:
    """Write ``voxels`` as a voxel ``.npz`` that :func:`load_voxels_npz` reads back."""
    p = Path(path)
    np.savez_compressed(p, occupied=np.asarray(voxels.occupied, dtype=bool), origin=np.asarray(voxels.grid.origin),
                        resolution=np.asarray(voxels.grid.spacing_m))
    return p if p.suffix == ".npz" else p.with_name(p.name + ".npz")


def load_geotiff_dem(path: str | os.PathLike[str]) -> HeightMap:
    """A height map from a single-band GeoTIFF DEM in a projected, metric CRS (see the module docstring).

    Raises
    ------
    ValueError
        Naming the file: ``tifffile`` missing, not a GeoTIFF, geographic or non-metric CRS, rotation,
        non-square pixels, several bands, NaN heights that are not the declared no-data value.
    """
    p = Path(path).expanduser()
    try:
        import tifffile
    except ImportError:
        raise ValueError(f"GeoTIFF {p}: reading GeoTIFF DEMs needs the 'tifffile' package (pip install tifffile);"
                         " or convert the DEM to a 16-bit PGM/PNG with a height map YAML") from None
    try:
        with tifffile.TiffFile(p) as tif:
            page = tif.pages[0]
            data = np.asarray(page.asarray(), dtype=np.float64)
            tags = {t.code: t.value for t in page.tags.values()}  # type: ignore[union-attr]  # page 0 is a TiffPage
    except FileNotFoundError:
        raise ValueError(f"GeoTIFF {p}: no such file") from None
    except Exception as exc:  # tifffile raises TiffFileError, OSError, ValueError... on a bad file
        raise ValueError(f"GeoTIFF {p}: cannot read ({exc})") from None
    if data.ndim == 3 and 1 in (data.shape[0], data.shape[-1]):
        data = data.reshape(data.shape[1:] if data.shape[0] == 1 else data.shape[:-1])
    if data.ndim != 2:
        raise ValueError(f"GeoTIFF {p}: need one band of heights, got an array of shape {data.shape}")
    if _TAG_TRANSFORMATION in tags:
        raise ValueError(f"GeoTIFF {p}: ModelTransformationTag (rotated or sheared raster) is not supported")
    if _TAG_PIXEL_SCALE not in tags or _TAG_TIEPOINT not in tags:
        raise ValueError(f"GeoTIFF {p}: no ModelPixelScaleTag/ModelTiepointTag: not georeferenced")
    keys = _geokeys(tags.get(_TAG_GEOKEYS), p)
    model = keys.get(_KEY_MODEL_TYPE, 1)
    if model != 1:
        kind = {2: "geographic (degrees)", 3: "geocentric"}.get(model, f"type {model}")
        raise ValueError(f"GeoTIFF {p}: the CRS is {kind}; reproject the DEM to a projected CRS in metres"
                         " (e.g. gdalwarp -t_srs EPSG:<UTM zone>)")
    for key, what in ((_KEY_LINEAR_UNITS, "horizontal"), (_KEY_VERTICAL_UNITS, "vertical")):
        if key in keys and keys[key] != _METRE:
            raise ValueError(f"GeoTIFF {p}: {what} units are EPSG unit {keys[key]}, not metres (9001)")
    scale = [float(s) for s in tags[_TAG_PIXEL_SCALE]]
    tie = [float(t) for t in tags[_TAG_TIEPOINT]]
    if len(scale) < 2 or len(tie) < 6 or not all(math.isfinite(v) for v in scale[:2] + tie[:6]):
        raise ValueError(f"GeoTIFF {p}: bad ModelPixelScale {scale} or ModelTiepoint {tie}")
    if len(tie) > 6:
        raise ValueError(f"GeoTIFF {p}: {len(tie) // 6} tie points (a warped raster) are not supported; use one")
    sx, sy = scale[0], scale[1]
    if sx <= 0 or sy <= 0 or abs(sx - sy) > 1e-6 * sx:
        raise ValueError(f"GeoTIFF {p}: pixels must be square, got {sx} x {sy} m (resample with gdalwarp -tr)")
    rows, cols = data.shape
    shift = 0.5 if keys.get(_KEY_RASTER_TYPE, 1) == 2 else 0.0  # PixelIsPoint: the tie point is a pixel centre
    x0 = tie[3] - (tie[0] + shift) * sx
    y_top = tie[4] + (tie[1] + shift) * sy
    heights = data[::-1].copy()  # raster row 0 = north; map row 0 = south
    unknown = np.zeros(heights.shape, dtype=bool)
    nodata = _nodata(tags.get(_TAG_GDAL_NODATA), p)
    if nodata is not None:
        unknown = np.isnan(heights) if math.isnan(nodata) else heights == nodata
    bad = ~np.isfinite(heights) & ~unknown
    if np.any(bad):
        raise ValueError(f"GeoTIFF {p}: {int(bad.sum())} non-finite heights that are not the no-data value")
    if np.any(unknown):
        _LOG.warning("GeoTIFF %s: %.1f%% no-data cells, taken as occupied columns", p, 100.0 * unknown.mean())
        heights[unknown] = np.inf
    grid = GridSpec.square((x0, y_top - rows * sy), sx, (rows, cols))
    return HeightMap(grid, heights)


# ---------------------------------------------------------------------------------------------- helpers
def _finite(doc: dict[str, Any], key: str, path: Path) -> float:
    value = _as_number(doc[key])
    if value is None:
        raise ValueError(f"height map YAML {path}: key {key!r} must be a finite number, got {doc[key]!r}")
    return value


def _positive(doc: dict[str, Any], key: str, path: Path) -> float:
    value = _finite(doc, key, path)
    if value <= 0:
        raise ValueError(f"height map YAML {path}: key {key!r} must be > 0, got {doc[key]!r}")
    return value


def _origin(doc: dict[str, Any], path: Path) -> tuple[float, float]:
    raw = doc["origin"]
    parsed = [_as_number(o) for o in raw] if isinstance(raw, list | tuple) else []
    if len(parsed) != 3 or any(v is None for v in parsed):
        raise ValueError(f"height map YAML {path}: key 'origin' must be [x, y, yaw] (3 finite numbers), got {raw!r}")
    if parsed[2] != 0.0:
        raise ValueError(f"height map YAML {path}: key 'origin' has yaw {parsed[2]!r}; rotated maps are not supported")
    return float(parsed[0]), float(parsed[1])  # type: ignore[arg-type]


def _limits(doc: dict[str, Any], path: Path) -> VerticalLimits:
    for key in ("floor_m", "ceiling_m"):
        if key not in doc:
            raise ValueError(f"height map YAML {path}: missing key {key!r}")
    dz = _positive(doc, "vertical_resolution_m", path) if "vertical_resolution_m" in doc else None
    clearance = _finite(doc, "clearance_m", path) if "clearance_m" in doc else 0.0
    try:
        return VerticalLimits(_finite(doc, "floor_m", path), _finite(doc, "ceiling_m", path), dz, clearance)
    except ValueError as exc:
        raise ValueError(f"height map YAML {path}: {exc}") from None


def _read_grey(image_path: Path, yaml_path: Path) -> np.ndarray:
    """Pixel values / full scale in 0..1, (ny, nx) with row 0 = the image's BOTTOM row."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(image_path) as img:
            img.load()
            mode = img.mode
            arr = np.asarray(img)
    except FileNotFoundError:
        raise ValueError(f"height map YAML {yaml_path}: key 'image': no such file {image_path}") from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise ValueError(f"height map YAML {yaml_path}: key 'image': cannot read {image_path} ({exc})") from None
    if mode == "L":
        full = 255.0
    elif mode in ("I", "I;16", "I;16B", "I;16L", "I;16N"):
        full = 65535.0
        if arr.size and (arr.min() < 0 or arr.max() > 65535):
            raise ValueError(f"height map YAML {yaml_path}: image {image_path} has values outside 0..65535")
    else:
        raise ValueError(f"height map YAML {yaml_path}: image {image_path} must be 8- or 16-bit grey, got mode {mode}")
    if arr.ndim != 2 or min(arr.shape) < 2:
        raise ValueError(f"height map YAML {yaml_path}: image {image_path} must be at least 2 x 2, got {arr.shape}")
    return np.ascontiguousarray(arr[::-1].astype(np.float64) / full)


def _geokeys(raw: Any, path: Path) -> dict[int, Any]:
    """GeoKeyDirectory (header 1, 1, 0, n; then n entries key, location, count, value) -> {key: value}.

    Only keys stored inline (location 0) are read; the others are not needed here.
    """
    if raw is None:
        return {}
    vals = [int(v) for v in raw]
    if len(vals) < 4 or vals[0] != 1:
        raise ValueError(f"GeoTIFF {path}: malformed GeoKeyDirectoryTag {vals[:8]}")
    out: dict[int, Any] = {}
    for k in range(vals[3]):
        entry = vals[4 + 4 * k: 8 + 4 * k]
        if len(entry) < 4:
            raise ValueError(f"GeoTIFF {path}: GeoKeyDirectoryTag is shorter than its {vals[3]} keys")
        if entry[1] == 0:
            out[entry[0]] = entry[3]
    return out


def _nodata(raw: Any, path: Path) -> float | None:
    if raw is None:
        return None
    text = raw.decode() if isinstance(raw, bytes) else str(raw)
    text = text.strip().strip("\x00")
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"GeoTIFF {path}: GDAL_NODATA {text!r} is not a number") from None
