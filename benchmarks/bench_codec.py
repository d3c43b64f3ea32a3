"""Drift template <-> PointCloud2 codec speed: numpy buffers vs a naive Python-list codec, side by side.

    .venv/bin/python benchmarks/bench_codec.py [--sizes 256 512 1024] [--repeat 5]

Prints milliseconds per encode and decode (best of --repeat, the naive baseline once per
size above 512: it takes seconds), the ratio naive / numpy, and the CDR (de)serialization
that a bag or DDS adds on top.
"""

from __future__ import annotations

import argparse
import array
import struct
import time
from collections.abc import Callable
from functools import partial

import numpy as np
from drift_forecast.codec import template_from_msg, template_to_msg
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField


def naive_encode(t: DriftTemplate) -> PointCloud2:
    """The textbook codec: a Python list of points, struct.pack, data as a list of ints."""
    xs, ys = t.grid.axis_centres()
    ny, nx = t.grid.shape
    u, v = t.u.tolist(), t.v.tolist()
    values: list[float] = []
    for i in range(ny):
        for j in range(nx):
            values.extend((xs[j], ys[i], u[i][j], v[i][j]))
    msg = PointCloud2()
    msg.header.frame_id = "map"
    msg.height, msg.width = ny, nx
    msg.fields = [PointField(name=n, offset=4 * k, datatype=PointField.FLOAT32, count=1) for k, n in enumerate("xyuv")]
    msg.point_step, msg.row_step, msg.is_dense = 16, 16 * nx, True
    msg.data = list(struct.pack(f"<{len(values)}f", *values))
    return msg


def naive_decode(msg: PointCloud2) -> DriftTemplate:
    """The textbook decoder: struct.iter_unpack into lists, regularity checked in Python."""
    ny, nx = msg.height, msg.width
    xs: list[float] = []
    ys: list[float] = []
    u = [[0.0] * nx for _ in range(ny)]
    v = [[0.0] * nx for _ in range(ny)]
    for k, (x, y, uu, vv) in enumerate(struct.iter_unpack("<4f", bytes(msg.data))):
        i, j = divmod(k, nx)
        if i == 0:
            xs.append(x)
        if j == 0:
            ys.append(y)
        u[i][j], v[i][j] = uu, vv
    grid = GridSpec.from_centres(np.array(xs), np.array(ys), atol=1e-3)
    return DriftTemplate.from_uv(grid, np.array(u), np.array(v))


def best_ms(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", nargs="+", type=int, default=[256, 512, 1024])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"{'grid':>10} {'MB':>6} | {'numpy enc':>9} {'numpy dec':>9} | {'naive enc':>9} {'naive dec':>9} |"
          f" {'enc x':>6} {'dec x':>6} | {'CDR ser':>7} {'CDR des':>7}   (ms; best of {args.repeat})")
    for n in args.sizes:
        grid = GridSpec.square((-0.5 * n, -0.5 * n), 1.0, (n, n))
        t = DriftTemplate(grid, rng.normal(size=(2, n, n)), valid_from_s=10.0)
        msg = template_to_msg(t)
        enc = best_ms(partial(template_to_msg, t), args.repeat)
        dec = best_ms(partial(template_from_msg, msg), args.repeat)
        slow_repeat = 1 if n > 512 else max(1, args.repeat // 2)
        nmsg = naive_encode(t)
        nenc = best_ms(partial(naive_encode, t), slow_repeat)
        ndec = best_ms(partial(naive_decode, nmsg), slow_repeat)
        back = template_from_msg(nmsg)  # both codecs agree on the wire
        assert np.array_equal(back.components, naive_decode(msg).components)
        cdr = serialize_message(msg)
        ser = best_ms(partial(serialize_message, msg), args.repeat)
        des = best_ms(partial(deserialize_message, cdr, PointCloud2), args.repeat)
        assert isinstance(msg.data, array.array)
        print(f"{n:>4}x{n:<5} {len(msg.data) / 1e6:>6.1f} | {enc:>9.2f} {dec:>9.2f} | {nenc:>9.1f} {ndec:>9.1f} |"
              f" {nenc / enc:>6.0f} {ndec / dec:>6.0f} | {ser:>7.2f} {des:>7.2f}")


if __name__ == "__main__":
    main()
