"""Occupancy maps in the nav2 ``map_server`` YAML format, ROS-free.

The YAML keys (nav2 ``map_io``)::

    image: demo.pgm            # relative to the YAML file (or absolute); pgm, png, bmp
    resolution: 5.0            # m per cell
    origin: [0.0, 0.0, 0.0]    # x, y of the lower-left corner of the image; yaw (must be 0 here)
    negate: 0                  # 1: dark = free, light = occupied
    occupied_thresh: 0.65
    free_thresh: 0.196
    mode: trinary              # trinary (default) | scale | raw

Pixel -> cell value exactly as nav2 ``loadMapFromFile``: ``shade`` = mean of the R,
G, B channels / 255 (in ``trinary`` mode an alpha channel, 255 = opaque, is averaged in
too); ``p = 1 - shade`` (``shade`` when ``negate``);

- trinary: p > occupied_thresh -> 100, p < free_thresh -> 0, else -1;
- scale: a pixel that is not fully opaque -> -1, else as trinary but values between
  the thresholds map linearly onto 1..99 (``rint((p - free) / (occ - free) * 100)``);
- raw: ``round(shade * 255)`` if in 0..100, else -1 (``negate`` and thresholds unused).

The image's top row is the map's TOP: cell row 0 is the image's bottom row (y up).
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.workspace import OccupancyMap, Workspace

__all__ = [
    "MAP_MODES",
    "default_demo_map",
    "load_map_yaml",
    "load_workspace",
    "checked_boxes",
    "yaml_image_path",
    "occupancy_from_boxes",
    "save_map_yaml",
    "DEMO_MAP_BOXES",
]

_LOG = logging.getLogger(__name__)

MAP_MODES = ("trinary", "scale", "raw")

#: Cell values (nav_msgs/OccupancyGrid).
OCCUPIED, FREE, UNKNOWN = 100, 0, -1

#: Grey levels written by nav2's map_saver in trinary mode.
_PIXEL_FREE, _PIXEL_OCCUPIED, _PIXEL_UNKNOWN = 254, 0, 205

#: Thresholds written by :func:`save_map_yaml` in trinary mode. The free threshold is ROS 1's
#: 0.196 rather than nav2 map_saver's 0.25: with 0.25 the unknown grey 205 (p = 0.196) would
#: read back as free.
SAVE_OCCUPIED_THRESH = 0.65
SAVE_FREE_THRESH = 0.196


def yaml_image_path(doc: dict[str, Any], path: Path, kind: str) -> Path:
    """The ``image`` of a map YAML ``doc`` read from ``path``: absolute, or relative to the YAML's folder (nav2's rule).

    Raises ``ValueError`` naming ``kind`` and the file when the key is missing or not a file name.
    """
    image = doc.get("image")
    if not isinstance(image, str) or not image.strip():
        raise ValueError(f"{kind} {path}: key 'image' must be a non-empty file name, got {image!r}")
    image_path = Path(image).expanduser()
    return image_path if image_path.is_absolute() else path.parent / image_path


def checked_boxes(boxes: Any, what: str, layout: str) -> np.ndarray:
    """``boxes`` as an (n, k) float array, k the fields of ``layout`` ``(xmin, ymin, xmax, ymax, ...)``.

    Raises
    ------
    ValueError
        Naming ``what``: a row that is not k finite numbers, or a min above its max.
    """
    k = layout.count(",") + 1
    arr = np.asarray(boxes, dtype=np.float64).reshape(-1, k) if len(boxes) else np.zeros((0, k))
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    if np.any(arr[:, 0] > arr[:, 2]) or np.any(arr[:, 1] > arr[:, 3]):
        raise ValueError(f"{what} must be {layout} with min <= max, got {arr.tolist()}")
    return arr


def occupancy_from_boxes(grid: GridSpec, boxes: Any, *, value: int = OCCUPIED) -> OccupancyMap:
    """A free map with axis-aligned rectangular obstacles.

    Parameters
    ----------
    grid : GridSpec
        2-D isotropic map grid.
    boxes : sequence of (xmin, ymin, xmax, ymax)
        Rectangles in world metres; a cell is occupied when its centre lies inside
        (closed box).
    value : int
        Cell value of the boxes (default 100, occupied).

    Raises
    ------
    ValueError
        On a box that is not 4 finite numbers with min <= max.
    """
    arr = checked_boxes(boxes, "boxes", "(xmin, ymin, xmax, ymax)")
    x, y = grid.cell_centres()
    data = np.zeros(grid.shape, dtype=np.int8)
    if arr.size:
        inside = (
            (x[None] >= arr[:, 0, None, None])
            & (x[None] <= arr[:, 2, None, None])
            & (y[None] >= arr[:, 1, None, None])
            & (y[None] <= arr[:, 3, None, None])
        ).any(axis=0)
        data[inside] = value
    return OccupancyMap(grid, data)


#: Obstacles of the default demo map, (xmin, ymin, xmax, ymax) in m on the 1 km square:
#: a few blocks in the spirit of the paper's figures 8-12, leaving the centre (where the
#: default vortex sits) and the usual start (100, 100) / goal (900, 900) corners free.
DEMO_MAP_BOXES = (
    (200.0, 550.0, 320.0, 800.0),
    (650.0, 180.0, 800.0, 330.0),
    (420.0, 80.0, 520.0, 260.0),
    (580.0, 700.0, 760.0, 780.0),
    (120.0, 300.0, 260.0, 380.0),
)


def default_demo_map() -> OccupancyMap:
    """The demo workspace: a 1 km square, 5 m cells (200 x 200), origin (0, 0), with ``DEMO_MAP_BOXES``."""
    return occupancy_from_boxes(GridSpec.square((0.0, 0.0), 5.0, (200, 200)), DEMO_MAP_BOXES)


def _read_yaml(path: Path) -> dict[str, Any]:
    import yaml  # PyYAML: a dependency of rclpy, installed with it

    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ValueError(f"map YAML {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"map YAML {path}: unreadable ({exc})") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"map YAML {path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"map YAML {path}: expected a mapping of keys, got {type(doc).__name__}")
    return doc


def _as_number(value: Any) -> float | None:
    """A finite number from a YAML value, also from text such as ``1e-05``.

    PyYAML (YAML 1.1) reads exponents without a dot as strings; nav2's yaml-cpp reads them as numbers.
    """
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def _yaml_float(value: float) -> str:
    """``repr`` of a float that every YAML reader takes as a number (``1e-05`` -> ``1.0e-05``)."""
    text = repr(float(value))
    mantissa, _, exponent = text.partition("e")
    if exponent and "." not in mantissa:
        text = f"{mantissa}.0e{exponent}"
    return text


def _number(doc: dict[str, Any], key: str, path: Path, default: float | None = None) -> float:
    if key not in doc:
        if default is None:
            raise ValueError(f"map YAML {path}: missing key {key!r}")
        return default
    value = _as_number(doc[key])
    if value is None:
        raise ValueError(f"map YAML {path}: key {key!r} must be a finite number, got {doc[key]!r}")
    return value


def load_map_yaml(path: str | os.PathLike[str]) -> OccupancyMap:
    """Load a nav2 ``map_server`` map (YAML + image), thresholds exactly as nav2.

    Parameters
    ----------
    path : str or path
        The YAML file; its ``image`` is relative to the YAML's folder unless absolute.

    Returns
    -------
    OccupancyMap
        Row 0 = the image's bottom row.

    Raises
    ------
    ValueError
        Naming the file and the key: missing/unreadable file or image, missing
        ``image``/``resolution``/``origin``/``occupied_thresh``/``free_thresh``,
        ``origin`` not [x, y, yaw], yaw != 0 (rotated maps are not supported),
        thresholds outside 0..1 or free > occupied, unknown ``mode``.
    """
    p = Path(path).expanduser()
    doc = _read_yaml(p)
    image_path = yaml_image_path(doc, p, "map YAML")
    resolution = _number(doc, "resolution", p)
    if resolution <= 0:
        raise ValueError(f"map YAML {p}: key 'resolution' must be > 0, got {resolution!r}")
    raw_origin = doc.get("origin")
    parsed = [_as_number(o) for o in raw_origin] if isinstance(raw_origin, (list, tuple)) else []
    origin = [o for o in parsed if o is not None]
    if len(parsed) != 3 or len(origin) != 3:
        raise ValueError(f"map YAML {p}: key 'origin' must be [x, y, yaw] (3 finite numbers), got {raw_origin!r}")
    if float(origin[2]) != 0.0:
        raise ValueError(f"map YAML {p}: key 'origin' has yaw {origin[2]!r}; rotated maps are not supported")
    occupied = _number(doc, "occupied_thresh", p)
    free = _number(doc, "free_thresh", p)
    if not (0.0 <= free <= 1.0 and 0.0 <= occupied <= 1.0):
        raise ValueError(f"map YAML {p}: thresholds must lie in 0..1, got free {free}, occupied {occupied}")
    if free > occupied:
        raise ValueError(f"map YAML {p}: free_thresh {free} must be <= occupied_thresh {occupied}")
    negate_raw = doc.get("negate", 0)
    if isinstance(negate_raw, bool) or (isinstance(negate_raw, int) and negate_raw in (0, 1)):
        negate = bool(negate_raw)
    else:
        raise ValueError(f"map YAML {p}: key 'negate' must be 0, 1, true or false, got {negate_raw!r}")
    mode = str(doc.get("mode", "trinary")).strip().lower()
    if mode not in MAP_MODES:
        raise ValueError(f"map YAML {p}: key 'mode' must be one of {', '.join(MAP_MODES)}, got {doc['mode']!r}")
    rgb, alpha = _read_image(image_path, p)
    data = pixels_to_occupancy(rgb, alpha, mode=mode, negate=negate, occupied_thresh=occupied, free_thresh=free)
    grid = GridSpec.square((float(origin[0]), float(origin[1])), resolution, data.shape)
    return OccupancyMap(grid, data)


def load_workspace(path: str | os.PathLike[str], *, unknown_is_obstacle: bool = True) -> Workspace:
    """The :class:`~hpf_common.workspace.Workspace` of a nav2 map YAML (:func:`load_map_yaml`, thresholded).

    Any failure (a missing or unreadable file, bad keys, an image that does not decode) is a ``ValueError``
    naming the path.
    """
    try:
        occ = load_map_yaml(path)
    except ValueError:
        raise
    except Exception as exc:  # OSError, yaml errors, image decoder errors
        raise ValueError(f"cannot read map '{path}': {exc}") from exc
    return Workspace.from_occupancy(occ.grid, occ.data, unknown_is_obstacle=unknown_is_obstacle)


def _read_image(image_path: Path, yaml_path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(rgb (h, w, 3) float 0..255 in image row order, alpha (h, w) 0..255 or None)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(image_path) as img:
            img.load()
            has_alpha = img.mode in ("RGBA", "LA", "PA", "La", "RGBa") or (
                img.mode == "P" and "transparency" in img.info
            )
            if img.mode in ("I", "I;16", "I;16B", "I;16L", "F"):
                # 16-bit / float greys: scale to 0..255 like GraphicsMagick's quantum scaling
                arr = np.asarray(img, dtype=np.float64)
                top = 65535.0 if img.mode.startswith("I") else 1.0
                grey = arr * (255.0 / top)
                return np.repeat(grey[..., None], 3, axis=2), None
            conv = img.convert("RGBA" if has_alpha else "RGB")
            arr = np.asarray(conv, dtype=np.float64)
    except FileNotFoundError:
        raise ValueError(f"map YAML {yaml_path}: key 'image': no such file {image_path}") from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise ValueError(f"map YAML {yaml_path}: key 'image': cannot read {image_path} ({exc})") from None
    if arr.ndim != 3 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"map YAML {yaml_path}: key 'image': {image_path} is empty")
    return arr[..., :3], (arr[..., 3] if has_alpha else None)


def pixels_to_occupancy(
    rgb: np.ndarray,
    alpha: np.ndarray | None,
    *,
    mode: str = "trinary",
    negate: bool = False,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.25,
) -> np.ndarray:
    """nav2 ``loadMapFromFile`` on pixel arrays; returns int8 (ny, nx) with row 0 = the image's bottom.

    ``rgb`` is (h, w, 3) in 0..255, image row 0 = top; ``alpha`` (h, w) in 0..255
    (255 opaque) or None. See the module docstring for the rules.
    """
    channels = [rgb[..., 0], rgb[..., 1], rgb[..., 2]]
    if mode == "trinary" and alpha is not None:
        channels.append(alpha)  # nav2 averages alpha in, in trinary mode only
    shade = np.mean(np.stack(channels), axis=0) / 255.0
    occ = shade if negate else 1.0 - shade
    out = np.full(shade.shape, UNKNOWN, dtype=np.int8)
    if mode == "trinary":
        out[occ < free_thresh] = FREE
        out[occupied_thresh < occ] = OCCUPIED
    elif mode == "scale":
        span = occupied_thresh - free_thresh
        with np.errstate(invalid="ignore", divide="ignore"):
            scaled = np.rint((occ - free_thresh) / span * 100.0) if span > 0 else np.zeros_like(occ)
        out = np.clip(scaled, 0, 100).astype(np.int8)
        out[occ < free_thresh] = FREE
        out[occupied_thresh < occ] = OCCUPIED
        if alpha is not None:
            out[alpha < 255] = UNKNOWN
    elif mode == "raw":
        value = np.round(shade * 255.0)
        inside = (value >= 0) & (value <= 100)
        out[inside] = value[inside].astype(np.int8)
    else:
        raise ValueError(f"map mode must be one of {', '.join(MAP_MODES)}, got {mode!r}")
    return np.ascontiguousarray(out[::-1])  # image top row = map top row


def occupancy_to_pixels(
    data: np.ndarray, *, mode: str = "trinary", free_thresh: float = SAVE_FREE_THRESH,
    occupied_thresh: float = SAVE_OCCUPIED_THRESH,
) -> tuple[np.ndarray, np.ndarray | None]:
    """nav2 ``map_saver`` pixel values: (grey uint8 (h, w) in image row order, alpha uint8 or None)."""
    values = np.asarray(data)[::-1].astype(np.int16)
    unknown = (values < 0) | (values > 100)
    alpha = None
    if mode == "trinary":
        grey = np.full(values.shape, _PIXEL_UNKNOWN, dtype=np.uint8)
        grey[values <= round(free_thresh * 100.0)] = _PIXEL_FREE
        grey[values >= round(occupied_thresh * 100.0)] = _PIXEL_OCCUPIED
        grey[unknown] = _PIXEL_UNKNOWN
    elif mode == "scale":
        grey = np.rint((100.0 - np.clip(values, 0, 100)) / 100.0 * 255.0).astype(np.uint8)
        grey[unknown] = 128
        alpha = np.where(unknown, 0, 255).astype(np.uint8)
    elif mode == "raw":
        grey = np.where(unknown, 255, np.clip(values, 0, 100)).astype(np.uint8)
    else:
        raise ValueError(f"map mode must be one of {', '.join(MAP_MODES)}, got {mode!r}")
    return grey, alpha


def save_map_yaml(
    path: str | os.PathLike[str],
    occupancy_map: OccupancyMap,
    *,
    image_name: str | None = None,
    mode: str = "trinary",
) -> Path:
    """Write a map as nav2 ``map_saver`` does: an image and a YAML next to it.

    Parameters
    ----------
    path : str or path
        The YAML file to write (``.yaml`` appended when missing).
    occupancy_map : OccupancyMap
        The map.
    image_name : str, optional
        Image file name, relative to the YAML's folder; default the YAML's stem with
        ``.pgm`` (``.png`` in scale mode, which needs an alpha channel for unknown cells).
    mode : str
        ``trinary`` (free <= 20 -> 254, occupied >= 65 -> 0, else 205; thresholds
        0.196 / 0.65 in the YAML), ``scale`` (grey (100 - v)/100, unknown transparent,
        thresholds 0 / 1 so that values read back exactly) or ``raw`` (grey = v,
        unknown 255, exact round trip).

    Returns
    -------
    Path
        The YAML file.

    Raises
    ------
    ValueError
        On an unknown mode, a scale-mode image that cannot hold alpha, or an image
        name with a folder outside the YAML's.
    """
    from PIL import Image

    if mode not in MAP_MODES:
        raise ValueError(f"map mode must be one of {', '.join(MAP_MODES)}, got {mode!r}")
    yaml_path = Path(path)
    if yaml_path.suffix.lower() not in (".yaml", ".yml"):
        yaml_path = yaml_path.with_name(yaml_path.name + ".yaml")
    name = image_name or (yaml_path.stem + (".png" if mode == "scale" else ".pgm"))
    if Path(name).is_absolute() or ".." in Path(name).parts:
        raise ValueError(f"image_name must be relative to the YAML's folder, got {name!r}")
    if mode == "scale" and Path(name).suffix.lower() not in (".png",):
        raise ValueError(f"scale mode needs an image with alpha (.png), got image_name {name!r}")
    if mode == "scale":
        free, occupied = 0.0, 1.0
    elif mode == "trinary":
        free, occupied = SAVE_FREE_THRESH, SAVE_OCCUPIED_THRESH
    else:
        free, occupied = 0.25, 0.65  # unused by raw mode; nav2 map_saver's defaults
    grey, alpha = occupancy_to_pixels(occupancy_map.data, mode=mode)
    image_path = yaml_path.parent / name
    image_path.parent.mkdir(parents=True, exist_ok=True)
    img = Image.fromarray(grey, mode="L") if alpha is None else Image.fromarray(np.stack([grey, alpha], -1), "LA")
    tmp_image = image_path.with_name(".tmp-" + image_path.name)
    img.save(tmp_image, format=_pil_format(image_path))
    ox, oy = occupancy_map.grid.origin
    text = (
        f"image: {name}\n"
        f"mode: {mode}\n"
        f"resolution: {_yaml_float(occupancy_map.resolution_m)}\n"
        f"origin: [{_yaml_float(ox)}, {_yaml_float(oy)}, 0.0]\n"
        f"negate: 0\n"
        f"occupied_thresh: {occupied!r}\n"
        f"free_thresh: {free!r}\n"
    )
    tmp_yaml = yaml_path.with_name(".tmp-" + yaml_path.name)
    tmp_yaml.write_text(text)
    os.replace(tmp_image, image_path)
    os.replace(tmp_yaml, yaml_path)
    return yaml_path


def _pil_format(path: Path) -> str:
    suffix = path.suffix.lower()
    formats = {".pgm": "PPM", ".png": "PNG", ".bmp": "BMP"}
    if suffix not in formats:
        raise ValueError(f"image_name must end in .pgm, .png or .bmp, got {path.name!r}")
    return formats[suffix]
