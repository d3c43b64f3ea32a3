"""Planner replan latency over real DDS vs the bare solve, guidance codec speed, cost-to-go field vs brute force.

    .venv/bin/python benchmarks/bench_replan.py [--sizes 128 256 512] [--repeat 3] [--write benchmarks/replan.md]

1. Replan: planner_node runs as a subprocess (its console script, real Fast DDS on a
   private domain, localhost). With a map, one template, a goal and odometry in place,
   the template is replaced (same stamp, a slightly different wind) and the time from
   publishing it to the new ``hpf/guidance`` arriving is the latency (and to the new
   ``hpf/path`` arriving: the guidance goes out as soon as the start policy is chosen,
   the path after the stitching). The node reports its policy time (warm-started solve +
   guidance + cost-to-go), its start-policy choice + guidance publish time and its stitching
   time (``plan_breakaway``: path integration) in ``hpf/status``; ROS overhead = latency -
   solve - choice (queue, transfer, decode, scheduling). Side by side: the same
   warm-started ``solve_policy`` (bare solve) and ``solve_policy`` + ``plan_breakaway``
   (bare plan) run in this process, right after each replan (the node idle, same machine load).
2. Guidance 512x512: ``guidance_to_msg`` / ``guidance_from_msg`` and CDR (de)serialization.
3. Cost-to-go: the field (one triangular solve; one-ring and characteristic variants) vs
   brute force (``integrate_paths`` vectorised over starts + ``path_metrics`` per path) from
   every free cell; above 128 the brute force is timed on a sample and scaled up (marked).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from drift_forecast.codec import occupancy_to_msg, template_to_msg
from drift_forecast.grid import GridSpec
from drift_forecast.maps import OccupancyMap
from drift_forecast.template import DriftTemplate

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))


def _problem(n: int) -> tuple[GridSpec, OccupancyMap, tuple[float, float], tuple[float, float]]:
    grid = GridSpec.square((0.0, 0.0), 1.0, (n, n))
    data = np.zeros(grid.shape, dtype=np.int8)
    a, b = int(0.4 * n), int(0.6 * n)
    data[a:b, a:b] = 100
    return grid, OccupancyMap(grid, data), (0.1 * n + 0.5, 0.1 * n + 0.5), (0.9 * n + 0.5, 0.9 * n + 0.5)


def _template(grid: GridSpec, u: float) -> DriftTemplate:
    return DriftTemplate.from_uv(grid, np.full(grid.shape, u), np.full(grid.shape, 1.0), valid_from_s=0.0)


def _settle(probe, quiet_s: float = 2.0) -> None:
    """Spin until no guidance arrived for ``quiet_s`` (the start-up requests have all been answered)."""
    count, since = len(probe.guidance), time.perf_counter()
    while time.perf_counter() - since < quiet_s:
        probe.spin()
        if len(probe.guidance) != count:
            count, since = len(probe.guidance), time.perf_counter()


def _replan_one(ctx, domain: int, tmp: str, n: int, repeat: int) -> dict:
    from hpf_planner.breakaway import BreakawayOptions, plan_breakaway
    from hpf_planner.policies import solve_policy
    from hpf_planner.solver import SolverOptions
    from hpf_planner.workspace import Workspace
    from ros_harness import NodeProcess, ros_env, wait_for
    from test_planner_dds import Probe

    grid, occ, start, goal = _problem(n)
    # the same warm-started policy solve (and the same stitching) in this process: the bare plan, run right
    # after each replan (the node idle), so both see the same machine load
    ws = Workspace.from_occupancy(grid, occ.data)
    options = SolverOptions()
    s0, g0 = np.array(start), np.array(goal)
    prev = solve_policy(ws, _template(grid, 3.0), 0, s0, g0, options, airspeed_mps=15.0)
    bare, bare_plan = [], []
    exe = str(Path(sys.executable).parent / "planner_node")
    node = NodeProcess([exe, "--ros-args", "-p", "workers:=1"], ros_env(domain), Path(tmp), f"planner{n}")
    probe = Probe(ctx, f"bench_probe_{n}")
    latencies, path_latencies, node_s, parts = [], [], [], []
    try:
        probe.wait(lambda: probe.pub_goal.get_subscription_count() > 0, "planner_node", node)
        for _attempt in range(5):  # large latched messages can miss a subscription still being matched
            wait_for(lambda: probe.pub_map.get_subscription_count() > 0 and probe.pub_tpl.get_subscription_count() > 0,
                     60, "map and template subscriptions", poll=probe.spin)
            probe.pub_map.publish(occupancy_to_msg(occ))
            probe.pub_tpl.publish(template_to_msg(_template(grid, 3.0)))
            probe.odom(start)
            probe.goal(goal)
            try:
                wait_for(lambda: probe.guidance, 60 + n * n / 5000, "first guidance", poll=probe.spin)
                break
            except AssertionError:
                print(f"  no guidance yet at {n}x{n}, publishing the inputs again", flush=True)
        _settle(probe)
        for k in range(repeat):
            seen, seen_status, seen_path = len(probe.guidance), len(probe.status), len(probe.paths)
            msg = template_to_msg(_template(grid, 3.0 + 0.2 * (k + 1)))
            t0 = time.perf_counter()
            probe.pub_tpl.publish(msg)
            wait_for(lambda s=seen: len(probe.guidance) > s, 600, "replanned guidance", poll=probe.spin)
            latencies.append(time.perf_counter() - t0)
            wait_for(lambda s=seen_path: len(probe.paths) > s, 600, "replanned path", poll=probe.spin)
            path_latencies.append(time.perf_counter() - t0)

            def ready(s=seen_status) -> list:
                return [v for _, m, v in probe.levels()[s:] if "plan ready" in m]

            wait_for(lambda: bool(ready()), 60, "status", poll=probe.spin)
            _settle(probe)
            vals = ready()[-1]
            node_s.append(float(vals["policies_seconds"]))
            parts.append([float(vals.get(k, "nan")) for k in ("queue_seconds", "stitch_seconds", "publish_seconds",
                                                               "decode_seconds", "guidance_seconds")])
            t0 = time.perf_counter()
            prev = solve_policy(ws, _template(grid, 3.0 + 0.2 * (k + 1)), 0, s0, g0, options,
                                initial=prev.solution.potential, airspeed_mps=15.0)
            t1 = time.perf_counter()
            plan_breakaway(ws, [prev], s0, g0, BreakawayOptions(airspeed_mps=15.0))
            bare.append(t1 - t0)
            bare_plan.append(time.perf_counter() - t0)
    finally:
        probe.close()
        node.stop()
    lat, ns = statistics.median(latencies), statistics.median(node_s)
    bs, bp = statistics.median(bare), statistics.median(bare_plan)
    queue, stitch, publish, decode, choose = np.median(np.array(parts), axis=0)
    path_lat = statistics.median(path_latencies)
    ros = lat - ns - choose
    print(f"replan {n}x{n}: guidance latency {lat * 1e3:.0f} ms, path latency {path_lat * 1e3:.0f} ms, node policy"
          f" {ns * 1e3:.0f} ms + start choice {choose * 1e3:.0f} ms (+ stitch {stitch * 1e3:.0f} ms after the"
          f" guidance), ROS overhead {ros * 1e3:.0f} ms (decode {decode * 1e3:.0f}, queue {queue * 1e3:.0f},"
          f" publish {publish * 1e3:.0f}); bare solve {bs * 1e3:.0f} ms, bare plan {bp * 1e3:.0f} ms", flush=True)
    return {"n": n, "latency_s": lat, "path_latency_s": path_lat, "node_policy_s": ns, "bare_s": bs,
            "bare_plan_s": bp, "ros_s": ros, "queue_s": queue, "stitch_s": stitch, "publish_s": publish,
            "decode_s": decode, "choose_s": choose}


def bench_replan(sizes: list[int], repeat: int) -> list[dict]:
    import rclpy
    from ros_harness import unique_domain

    with unique_domain() as domain, tempfile.TemporaryDirectory() as tmp:
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        try:
            return [_replan_one(ctx, domain, tmp, n, repeat) for n in sizes]
        finally:
            ctx.try_shutdown()


def bench_codec(n: int, repeat: int) -> dict:
    from hpf_planner.codec import guidance_from_msg, guidance_to_msg
    from hpf_planner.guidance import GuidanceField
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2

    grid = GridSpec.square((0.0, 0.0), 1.0, (n, n))
    x, y = grid.cell_centres()
    ang = np.arctan2(y - n / 2, x - n / 2)
    field = GuidanceField(grid, np.hypot(x, y) / n, np.stack([np.cos(ang), np.sin(ang)]))

    def best(fn) -> float:
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return min(times)

    msg = guidance_to_msg(field, 0.0)
    raw = serialize_message(msg)
    out = {
        "n": n,
        "encode_ms": 1e3 * best(lambda: guidance_to_msg(field, 0.0)),
        "decode_ms": 1e3 * best(lambda: guidance_from_msg(msg)),
        "serialize_ms": 1e3 * best(lambda: serialize_message(msg)),
        "deserialize_ms": 1e3 * best(lambda: deserialize_message(raw, PointCloud2)),
        "mbytes": len(raw) / 1e6,
    }
    print(f"guidance {n}x{n}: encode {out['encode_ms']:.1f} ms, decode {out['decode_ms']:.1f} ms,"
          f" CDR {out['serialize_ms']:.1f} / {out['deserialize_ms']:.1f} ms, {out['mbytes']:.1f} MB", flush=True)
    return out


def bench_cost_to_go(sizes: list[int], sample: int = 2000) -> list[dict]:
    from hpf_planner.cost_to_go import cost_to_go
    from hpf_planner.metrics import path_metrics
    from hpf_planner.navigation import guidance_field, integrate_paths
    from hpf_planner.solver import SolverOptions, solve_potential
    from hpf_planner.workspace import Workspace

    rows = []
    for n in sizes:
        grid, occ, start, goal = _problem(n)
        ws = Workspace.from_occupancy(grid, occ.data)
        drift = _template(grid, 3.0)
        sol = solve_potential(ws, drift, start, goal, SolverOptions())
        field = guidance_field(ws, sol)
        t0 = time.perf_counter()
        ring = cost_to_go(ws, field, drift, np.array(goal), airspeed_mps=15.0, substeps=0)
        t_ring = time.perf_counter() - t0
        t0 = time.perf_counter()
        chars = cost_to_go(ws, field, drift, np.array(goal), airspeed_mps=15.0)
        t_chars = time.perf_counter() - t0
        pts = grid.points()[ws.free.ravel()]
        rng = np.random.default_rng(0)
        picked = pts if len(pts) <= sample else pts[rng.choice(len(pts), sample, replace=False)]
        t0 = time.perf_counter()
        paths = integrate_paths(field, ws, picked, goal)
        costs = np.array([path_metrics(p.points, drift, ws, airspeed_mps=15.0).cost_U for p in paths])
        t_brute = (time.perf_counter() - t0) * len(pts) / len(picked)
        ok = np.array([p.reached for p in paths])
        u_ring, u_chars = ring.cost_at(picked), chars.cost_at(picked)

        row = {"n": n, "ring_s": t_ring, "chars_s": t_chars, "brute_s": t_brute, "scaled": len(picked) < len(pts),
               "ring_err": _median_rel(u_ring[ok], costs[ok]), "chars_err": _median_rel(u_chars[ok], costs[ok])}
        rows.append(row)
        print(f"cost-to-go {n}x{n}: one-ring {t_ring:.2f} s (median err {row['ring_err']:.1%}), characteristics"
              f" {t_chars:.2f} s ({row['chars_err']:.1%}), brute force {t_brute:.1f} s"
              f"{' (scaled from a sample)' if row['scaled'] else ''}", flush=True)
    return rows


def _median_rel(u: np.ndarray, ref: np.ndarray) -> float:
    return float(np.median(np.abs(u - ref) / np.maximum(ref, 1.0)))


def _markdown(replan: list[dict], codec: dict, ctg: list[dict], cmd: str) -> str:
    lines = ["# Replan latency and cost-to-go benchmark", "", f"    {cmd}", "",
             "| grid | latency: new template on the wire -> new guidance on the wire (ms)"
             " | -> new path on the wire (ms) | node: policy solve (ms)"
             " | node: start-policy choice + guidance encode/publish (ms)"
             " | node: stitching (path integration, after the guidance) (ms)"
             " | ROS overhead = latency - solve - choice (ms)"
             " | of which template decode / queue / publish path+markers (ms) | bare solve here (ms)"
             " | latency - node solve (ms) | latency - bare solve (ms)"
             " | bare plan here: solve + stitching (ms) | latency / bare plan |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in replan:
        lines.append(f"| {r['n']}x{r['n']} | {r['latency_s'] * 1e3:.0f} | {r['path_latency_s'] * 1e3:.0f} |"
                     f" {r['node_policy_s'] * 1e3:.0f} | {r['choose_s'] * 1e3:.1f} |"
                     f" {r['stitch_s'] * 1e3:.0f} | {r['ros_s'] * 1e3:.0f} | {r['decode_s'] * 1e3:.0f} /"
                     f" {r['queue_s'] * 1e3:.0f} /"
                     f" {r['publish_s'] * 1e3:.0f} | {r['bare_s'] * 1e3:.0f} |"
                     f" {(r['latency_s'] - r['node_policy_s']) * 1e3:.0f} |"
                     f" {(r['latency_s'] - r['bare_s']) * 1e3:.0f} | {r['bare_plan_s'] * 1e3:.0f} |"
                     f" {r['latency_s'] / r['bare_plan_s']:.2f} |")
    lines += ["", f"Guidance {codec['n']}x{codec['n']} ({codec['mbytes']:.1f} MB): encode {codec['encode_ms']:.1f} ms,"
              f" decode {codec['decode_ms']:.1f} ms, CDR serialize {codec['serialize_ms']:.1f} ms, deserialize"
              f" {codec['deserialize_ms']:.1f} ms.", "",
              "| grid | cost-to-go one-ring (s) | characteristics (s) | brute force from every free cell (s) |"
              " field / brute | median rel. error one-ring | characteristics |", "|---|---|---|---|---|---|---|"]
    for r in ctg:
        star = "*" if r["scaled"] else ""
        lines.append(f"| {r['n']}x{r['n']} | {r['ring_s']:.2f} | {r['chars_s']:.2f} | {r['brute_s']:.1f}{star} |"
                     f" {r['chars_s'] / r['brute_s']:.3f} | {r['ring_err']:.1%} | {r['chars_err']:.1%} |")
    lines += ["", "\\* timed on a 2000-point sample and scaled to all free cells.", ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", type=int, default=[128, 256, 512])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--write", type=Path, default=None, help="also write the tables as markdown")
    args = ap.parse_args()
    replan = bench_replan(args.sizes, args.repeat)
    codec = bench_codec(512, 5)
    ctg = bench_cost_to_go(args.sizes)
    cmd = "python benchmarks/bench_replan.py " + " ".join(sys.argv[1:])
    text = _markdown(replan, codec, ctg, cmd)
    print(text)
    if args.write:
        args.write.write_text(text)


if __name__ == "__main__":
    main()
