"""Re-plan cost: the planner node over real DDS and the same plan in this process, part by part, vs its PDE solve.

    .venv/bin/python benchmarks/bench_replan.py [--sizes 256 512] [--repeat 3] [--no-ros [--cpu] [--baseline DIR]]
        [--write FILE.md]

1. Re-plan over DDS. planner_node runs as a subprocess (its console script, the default Fast DDS
   transports on a private domain, localhost, ``workers:=1``). With a map, one template, a goal and
   odometry in place and the node settled (the guidance its heartbeat vouches for is the last one
   received, and "plan ready" came after it), the template is replaced (same stamp, a slightly
   different wind). The NEW plan's messages are told from stale ones by their identity: the node stamps
   the guidance and the path with the time the re-plan was requested (``header.stamp`` = the plan's
   start time, at or after the template's publication on the same clock), the guidance digest
   (``codec.guidance_digest``) must be one the node's ``hpf/heartbeat`` vouches for, and the "plan ready"
   status must carry a later template version than the previous plan's (``inputs_version``). Latencies
   from publishing the template: to the first new guidance (with several candidates the start policy's raw
   field, published before the stitching; with one, the stitched guidance with its launch pursuit), to the
   final guidance and to the new path. Wire overhead = first-guidance latency - the node's own work before
   that guidance left (its status's ``guidance_out_seconds``; on a tree without it, policy solve + start
   choice + encode/publish): template transfer and decode, the request's queue, the guidance's transfer and
   its deserialization here.
2. The same plan in this process (ROS-free core, the codec's encoders), right after each re-plan with the
   node idle: the PDE solve, the guidance field, the cost-to-go map (0 where the plan read none: one template),
   the start choice (with one template: its path from the start, traced there) + first guidance
   encode, the stitching (path integration), the launch guidance, and the final guidance + path +
   breakaway points + markers encode. Whole plan / PDE solve, against the plan's own warm-started
   solve and against a cold solve of the same template (``hpf-plan``'s ``solve_seconds``). ``--cpu`` (with
   ``--no-ros``): all these clocks read CPU time instead of wall time. ``--baseline DIR`` (with ``--no-ros``):
   the same re-plans also by the ``hpf_planner`` of checkout DIR, imported as ``hpf_baseline`` in this process
   and interleaved with this tree's re-plan by re-plan (the ratio: the median of the per-re-plan ratios).
3. Guidance 512x512: ``guidance_to_msg`` / ``guidance_from_msg`` and CDR (de)serialization.
4. Cost-to-go: the field (one triangular solve; one-ring and characteristic variants) vs brute force
   (``navigation.integrate_paths`` vectorised over starts + ``path_metrics`` per path) from every free
   cell; above 128 the brute force is timed on a sample and scaled up (marked).

The script runs against whatever ``hpf_planner`` is importable (``PYTHONPATH`` first): the same file
measures a checkout of an older commit (``git worktree add``), node included.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from drift_forecast.codec import occupancy_to_msg, template_to_msg
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import OccupancyMap

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

AIRSPEED_MPS = 15.0


def _problem(n: int) -> tuple[GridSpec, OccupancyMap, tuple[float, float], tuple[float, float]]:
    grid = GridSpec.square((0.0, 0.0), 1.0, (n, n))
    data = np.zeros(grid.shape, dtype=np.int8)
    a, b = int(0.4 * n), int(0.6 * n)
    data[a:b, a:b] = 100
    return grid, OccupancyMap(grid, data), (0.1 * n + 0.5, 0.1 * n + 0.5), (0.9 * n + 0.5, 0.9 * n + 0.5)


def _template(grid: GridSpec, u: float) -> DriftTemplate:
    return DriftTemplate.from_uv(grid, np.full(grid.shape, u), np.full(grid.shape, 1.0), valid_from_s=0.0)


# --------------------------------------------------------------------------- the plan in this process
def planner_package(root: str | None) -> str:
    """The name of the ``hpf_planner`` to plan with: this tree's, or checkout ``root``'s imported as ``hpf_baseline``.

    The baseline's relative imports resolve inside that copy; ``hpf_common`` and ``drift_forecast`` are this
    tree's (the inputs are the same), so both planners run in this process, interleaved.
    """
    if root is None:
        return "hpf_planner"
    from bench_solver import import_baseline

    return import_baseline(root, "pipeline")


class BarePlanner:
    """The node's plan (``plan_mission`` + launch guidance + the codec's encoders) in this process, timed by part.

    ``package``: the planner package to plan with (:func:`planner_package`).
    """

    def __init__(self, n: int, package: str = "hpf_planner") -> None:
        import importlib

        from hpf_common.workspace import Workspace

        self.m = {name: importlib.import_module(f"{package}.{name}")
                  for name in ("breakaway", "codec", "margin", "pipeline", "plan_request", "policies", "pursuit",
                               "solver")}
        self.grid, occ, start, goal = _problem(n)
        self.ws = Workspace.from_occupancy(self.grid, occ.data)
        self.start, self.goal = np.array(start), np.array(goal)
        self.pool = self.m["policies"].PolicySolver(1)  # warm starts, in-process: the node's pool with workers:=1

    def plan(self, u: float) -> dict[str, float]:
        from hpf_common.timeline import Forecast

        BreakawayOptions = self.m["breakaway"].BreakawayOptions
        extend_into_margin = self.m["margin"].extend_into_margin
        plan_mission = self.m["pipeline"].plan_mission
        launch_guidance = self.m["pursuit"].launch_guidance
        SolverOptions = self.m["solver"].SolverOptions
        codec = self.m["codec"]

        stamps: dict[str, float] = {}

        def on_start(policies, choice) -> None:  # as the tree's node: its early guidance, encoded before stitching
            stamps["choice"] = time.perf_counter()
            field = self.m["plan_request"].early_guidance(policies, choice, self.ws, SimpleNamespace(radius_m=0.0))
            if field is not None:
                codec.guidance_to_msg(field, choice.start_time_s)
            stamps["early"] = time.perf_counter()

        t0 = time.perf_counter()
        planned = plan_mission(self.ws, Forecast([_template(self.grid, u)]), self.start, self.goal,
                               solver=SolverOptions(), breakaway=BreakawayOptions(airspeed_mps=AIRSPEED_MPS),
                               pool=self.pool, on_start=on_start)
        t1 = time.perf_counter()
        policies, plan = planned.multi.policies, planned.multi.plan
        launch = launch_guidance(policies[plan.segments[0].policy].field, self.ws, np.asarray(plan.points)[:, :2])
        t2 = time.perf_counter()
        codec.guidance_to_msg(extend_into_margin(launch, self.ws, 0.0), plan.start_time_s)
        getattr(codec, "path_to_cdr", codec.path_to_msg)(plan.points, plan.pass_times_s)  # the tree's node's encoder
        codec.poses_to_msg(plan.breakaway_points)
        getattr(codec, "markers_to_cdr", codec.markers_to_msg)(launch, plan.points, plan.points[0], self.goal,
                                                                plan.breakaway_points)
        t3 = time.perf_counter()
        pde = sum(p.solution.seconds for p in policies)
        # a lazy cost-to-go map (policies.LazyCostToGo) that the plan did not read was not computed: 0 s (and it is
        # not computed here)
        cost = sum(p.cost.seconds for p in policies if getattr(p.cost, "computed", True))
        policy = sum(p.seconds for p in policies)
        return {
            "pde_s": pde, "cost_s": cost, "guidance_field_s": policy - pde - cost,
            "setup_s": stamps["choice"] - t0 - policy,  # forecast on the grid, margin, start choice
            "early_s": stamps["early"] - stamps["choice"], "stitch_s": t1 - stamps["early"], "launch_s": t2 - t1,
            "encode_s": t3 - t2, "whole_s": t3 - t0, "reached": float(plan.reached),
        }

    def cold_pde(self, u: float) -> float:
        pol = self.m["policies"].solve_policy(self.ws, _template(self.grid, u), 0, self.start, self.goal,
                                              self.m["solver"].SolverOptions(), airspeed_mps=AIRSPEED_MPS)
        return float(pol.solution.seconds)


# --------------------------------------------------------------------------- the node over DDS
class _Recorder:
    """Guidance, path and heartbeat arrivals on the probe's node.

    Guidance: (arrival s, header stamp s, digest, arrival wall-clock s); paths: (arrival s, stamp s);
    heartbeats: (arrival s, the digest it vouches for).
    """

    def __init__(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus
        from hpf_common.ros.qos import qos
        from nav_msgs.msg import Path as PathMsg
        from sensor_msgs.msg import PointCloud2

        self.guidance: list[tuple[float, float, str, float]] = []
        self.paths: list[tuple[float, float]] = []
        self.vouched: list[tuple[float, str]] = []
        node.create_subscription(PointCloud2, "hpf/guidance", self._on_guidance, qos("hpf/guidance"))
        node.create_subscription(PathMsg, "hpf/path", self._on_path, qos("hpf/path"))
        node.create_subscription(DiagnosticStatus, "hpf/heartbeat", self._on_beat, qos("hpf/heartbeat"))

    def _on_guidance(self, msg) -> None:
        from drift_forecast.codec import stamp_to_seconds
        from hpf_planner.codec import guidance_digest

        arrival, wall = time.perf_counter(), time.time()
        self.guidance.append((arrival, stamp_to_seconds(msg.header.stamp), guidance_digest(msg), wall))

    def _on_path(self, msg) -> None:
        from drift_forecast.codec import stamp_to_seconds

        self.paths.append((time.perf_counter(), stamp_to_seconds(msg.header.stamp)))

    def _on_beat(self, msg) -> None:
        self.vouched.append((time.perf_counter(), msg.message))


def _ready(probe, since: int) -> list[dict]:
    """The "plan ready" statuses received from index ``since`` on (their values)."""
    return [v for _, m, v in probe.levels()[since:] if "plan ready" in m]


def _version(values: dict) -> int:
    """The template store's version a "plan ready" status was planned with (``inputs_version`` = map, templates,
    goal versions)."""
    return int(values["inputs_version"].strip("()").split(",")[1])


def _settled(probe, rec: _Recorder, quiet_s: float = 0.5) -> bool:
    """The guidance the heartbeat vouches for is the last one received, quiet since, and "plan ready" came after it."""
    if not rec.guidance or not rec.vouched or rec.vouched[-1][1] != rec.guidance[-1][2]:
        return False
    return time.perf_counter() - rec.guidance[-1][0] >= quiet_s and bool(_ready(probe, 0))


def _replan_one(ctx, domain: int, tmp: str, n: int, repeat: int) -> dict:
    from ros_harness import NodeProcess, ros_env, wait_for
    from test_planner_dds import Probe

    grid, occ, start, goal = _problem(n)
    bare = BarePlanner(n)
    bare.plan(3.0)  # the same warm start chain as the node's
    exe = str(Path(sys.executable).parent / "planner_node")
    node = NodeProcess([exe, "--ros-args", "-p", "workers:=1"], ros_env(domain), Path(tmp), f"planner{n}")
    probe = Probe(ctx, f"bench_probe_{n}")
    rec = _Recorder(probe.node)
    rows: list[dict] = []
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
                wait_for(lambda: rec.guidance, 60 + n * n / 5000, "first guidance", poll=probe.spin)
                break
            except AssertionError:
                print(f"  no guidance yet at {n}x{n}, publishing the inputs again", flush=True)
        wait_for(lambda: _settled(probe, rec), 120, "the first plan to settle", poll=probe.spin)
        quiet = time.monotonic() + 2.0  # the start-up's requests (map, template, odometry, goal) all answered
        while time.monotonic() < quiet or not _settled(probe, rec):
            probe.spin()
        version = max(_version(v) for v in _ready(probe, 0))
        for k in range(repeat):
            u = 3.0 + 0.2 * (k + 1)
            seen_g, seen_p, seen_s = len(rec.guidance), len(rec.paths), len(probe.status)
            msg = template_to_msg(_template(grid, u))
            t_wall, t0 = time.time(), time.perf_counter()
            probe.pub_tpl.publish(msg)

            def new_guidance(s=seen_g, tw=t_wall) -> list[tuple[float, float, str, float]]:
                return [g for g in rec.guidance[s:] if g[1] >= tw]

            wait_for(lambda: bool(new_guidance()), 600, "the re-plan's guidance", poll=probe.spin)
            first = new_guidance()[0]
            wait_for(lambda s=seen_p, tw=t_wall: any(p[1] >= tw for p in rec.paths[s:]), 600, "the re-plan's path",
                     poll=probe.spin)
            path_at = next(p[0] for p in rec.paths[seen_p:] if p[1] >= t_wall)
            # "plan ready" for a plan made with the new template (the 1 Hz status repeats the last one's until then)
            def ready_new(s=seen_s, old=version) -> list[dict]:
                return [v for v in _ready(probe, s) if _version(v) > old]

            wait_for(lambda: bool(ready_new()), 120, "plan ready with the new template", poll=probe.spin)
            wait_for(lambda: _settled(probe, rec), 120, "the re-plan to settle", poll=probe.spin)
            vals = ready_new()[-1]
            version = _version(vals)
            vouched = {d for t, d in rec.vouched if t >= t0}
            if first[2] not in vouched:
                raise AssertionError("the first new guidance was never vouched for by the node's heartbeat")
            final = next(g for g in reversed(rec.guidance) if g[2] == rec.vouched[-1][1])
            if final[1] < t_wall:
                raise AssertionError("the vouched guidance is not the re-plan's")
            row = {"latency_s": first[0] - t0, "final_latency_s": final[0] - t0, "path_latency_s": path_at - t0}
            for key in ("policies_seconds", "guidance_seconds", "stitch_seconds", "publish_seconds",
                        "decode_seconds", "queue_seconds"):
                row[key] = float(vals.get(key, "nan"))
            # the node's work before its first guidance left: its own stamp of that (guidance_out_seconds), or on a
            # tree without one, the solve + start choice + the early guidance's publication
            before = float(vals.get("guidance_out_seconds", row["policies_seconds"] + row["guidance_seconds"]))
            row["node_before_s"] = before
            row["wire_s"] = row["latency_s"] - before
            # split by the guidance's stamp (the re-plan's request time on the node, the same clock as time.time()):
            # template in = published here -> decoded and the re-plan requested there; guidance out = its
            # publication there -> its arrival here
            row["wire_in_s"] = first[1] - t_wall
            row["wire_out_s"] = first[3] - first[1] - row["queue_seconds"] - before
            row["node_plan_s"] = (row["policies_seconds"] + row["guidance_seconds"] + row["stitch_seconds"]
                                  + row["publish_seconds"])
            row.update({f"bare_{key}": val for key, val in bare.plan(u).items()})
            rows.append(row)
            print(f"  re-plan {k + 1}: first guidance {row['latency_s'] * 1e3:.0f} ms"
                  f" (wire {row['wire_s'] * 1e3:.0f} ms:"
                  f" in {row['wire_in_s'] * 1e3:.0f}, queue {row['queue_seconds'] * 1e3:.0f}, out"
                  f" {row['wire_out_s'] * 1e3:.0f}), {len(rec.guidance) - seen_g} new guidance messages", flush=True)
    finally:
        probe.close()
        node.stop()
    out: dict[str, float] = {"n": n}
    for key in rows[0]:
        out[key] = statistics.median(r[key] for r in rows)
    out["cold_pde_s"] = statistics.median(bare.cold_pde(3.0 + 0.2 * (k + 1)) for k in range(min(repeat, 3)))
    print(f"replan {n}x{n}: first guidance {out['latency_s'] * 1e3:.0f} ms (node work before it"
          f" {out['node_before_s'] * 1e3:.0f} ms, wire {out['wire_s'] * 1e3:.0f} ms:"
          f" template in {out['wire_in_s'] * 1e3:.0f} (decode {out['decode_seconds'] * 1e3:.0f}), queue"
          f" {out['queue_seconds'] * 1e3:.0f}, guidance out {out['wire_out_s'] * 1e3:.0f}), final guidance"
          f" {out['final_latency_s'] * 1e3:.0f} ms, path {out['path_latency_s'] * 1e3:.0f} ms; node plan"
          f" {out['node_plan_s'] * 1e3:.0f} ms; here: PDE {out['bare_pde_s'] * 1e3:.0f} ms, whole plan"
          f" {out['bare_whole_s'] * 1e3:.0f} ms ({out['bare_whole_s'] / out['bare_pde_s']:.2f}x)", flush=True)
    return out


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


def bench_bare(sizes: list[int], repeat: int, baseline: str | None = None) -> list[dict]:
    """Section 2 alone (no ROS): the in-process plan, ``repeat`` re-plans after a first one.

    With ``baseline`` (a checkout, :func:`planner_package`) its planner plans the same re-plans in this process,
    interleaved with this tree's (the order alternating per re-plan): one row per tree and size, "whole / PDE"
    the median of the per-re-plan ratios.
    """
    trees = [("baseline", planner_package(baseline))] if baseline else []
    trees.append(("this tree" if baseline else "", "hpf_planner"))
    rows = []
    for n in sizes:
        bare = {name: BarePlanner(n, package) for name, package in trees}
        for b in bare.values():
            b.plan(3.0)
        runs: dict[str, list[dict[str, float]]] = {name: [] for name in bare}
        for k in range(repeat):
            for name in (list(bare) if k % 2 == 0 else list(bare)[::-1]):
                runs[name].append(bare[name].plan(3.0 + 0.2 * (k + 1)))
        for name, b in bare.items():
            out: dict[str, float | str] = {"n": n, "tree": name}
            out.update({f"bare_{key}": statistics.median(r[key] for r in runs[name]) for key in runs[name][0]})
            out["bare_ratio"] = statistics.median(r["whole_s"] / r["pde_s"] for r in runs[name])
            out["cold_pde_s"] = statistics.median(b.cold_pde(3.0 + 0.2 * (k + 1)) for k in range(min(repeat, 3)))
            print(f"plan {n}x{n} here{' (' + name + ')' if name else ''}: PDE {out['bare_pde_s'] * 1e3:.0f} ms,"
                  f" whole plan {out['bare_whole_s'] * 1e3:.0f} ms ({out['bare_ratio']:.2f}x;"
                  f" cold PDE {out['cold_pde_s'] * 1e3:.0f} ms)", flush=True)
            rows.append(out)
    return rows


def bench_codec(n: int, repeat: int) -> dict:
    from hpf_common.guidance import GuidanceField
    from hpf_planner.codec import guidance_from_msg, guidance_to_msg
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
    from hpf_common.workspace import Workspace
    from hpf_planner.cost_to_go import cost_to_go
    from hpf_planner.metrics import path_metrics
    from hpf_planner.navigation import guidance_field, integrate_paths
    from hpf_planner.policies import solve_policy
    from hpf_planner.solver import SolverOptions

    rows = []
    for n in sizes:
        grid, occ, start, goal = _problem(n)
        ws = Workspace.from_occupancy(grid, occ.data)
        drift = _template(grid, 3.0)
        sol = solve_policy(ws, drift, 0, np.array(start), np.array(goal), SolverOptions()).solution
        field = guidance_field(ws, sol)
        t0 = time.perf_counter()
        ring = cost_to_go(ws, field, drift, np.array(goal), airspeed_mps=AIRSPEED_MPS, substeps=0)
        t_ring = time.perf_counter() - t0
        t0 = time.perf_counter()
        chars = cost_to_go(ws, field, drift, np.array(goal), airspeed_mps=AIRSPEED_MPS)
        t_chars = time.perf_counter() - t0
        pts = grid.points()[ws.free.ravel()]
        rng = np.random.default_rng(0)
        picked = pts if len(pts) <= sample else pts[rng.choice(len(pts), sample, replace=False)]
        t0 = time.perf_counter()
        paths = integrate_paths(field, ws, picked, goal)
        costs = np.array([path_metrics(p.points, drift, ws, airspeed_mps=AIRSPEED_MPS).cost_U for p in paths])
        t_brute = (time.perf_counter() - t0) * len(pts) / len(picked)
        ok = np.array([p.reached for p in paths])
        u_ring, u_chars = ring.cost_at(picked), chars.cost_at(picked)

        row = {"n": n, "ring_s": t_ring, "chars_s": t_chars, "brute_s": t_brute, "scaled": len(picked) < len(pts),
               "ring_err": _median_rel(u_ring[ok], costs[ok]), "chars_err": _median_rel(u_chars[ok], costs[ok]),
               "chars_p90": _quantile_rel(u_chars[ok], costs[ok], 0.9)}
        rows.append(row)
        print(f"cost-to-go {n}x{n}: one-ring {t_ring:.2f} s (median err {row['ring_err']:.1%}), characteristics"
              f" {t_chars:.2f} s ({row['chars_err']:.1%}, 90th percentile {row['chars_p90']:.1%}), brute force"
              f" {t_brute:.1f} s{' (scaled from a sample)' if row['scaled'] else ''}", flush=True)
    return rows


def _median_rel(u: np.ndarray, ref: np.ndarray) -> float:
    return float(np.median(np.abs(u - ref) / np.maximum(ref, 1.0)))


def _quantile_rel(u: np.ndarray, ref: np.ndarray, q: float) -> float:
    return float(np.quantile(np.abs(u - ref) / np.maximum(ref, 1.0), q))


def _ms(v: float) -> str:
    return f"{v * 1e3:.0f}" if np.isfinite(v) else "n/a"


def _markdown(replan: list[dict], codec: dict | None, ctg: list[dict], cmd: str) -> str:
    clock = "CPU ms" if time.perf_counter is time.process_time else "ms"
    lines = ["# Re-plan benchmark", "", f"    {cmd}", "",
             f"The plan in this process ({clock}, medians):", "",
             "| grid | PDE solve (warm) | guidance field | cost-to-go | set-up + start choice | first guidance encode"
             " | stitching | launch guidance | final encode (guidance, path, points, markers) | whole plan"
             " | whole / PDE | cold PDE solve | whole / cold PDE |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in replan:
        tree = f" {r['tree']}" if r.get("tree") else ""
        lines.append(
            f"| {r['n']}x{r['n']}{tree} | {_ms(r['bare_pde_s'])} | {_ms(r['bare_guidance_field_s'])} |"
            f" {_ms(r['bare_cost_s'])} | {_ms(r['bare_setup_s'])} | {_ms(r['bare_early_s'])} |"
            f" {_ms(r['bare_stitch_s'])} | {_ms(r['bare_launch_s'])} | {_ms(r['bare_encode_s'])} |"
            f" {_ms(r['bare_whole_s'])} | {r.get('bare_ratio', r['bare_whole_s'] / r['bare_pde_s']):.2f} |"
            f" {_ms(r['cold_pde_s'])} |"
            f" {r['bare_whole_s'] / r['cold_pde_s']:.2f} |")
    if replan and "latency_s" in replan[0]:
        lines += ["", "The node over DDS (ms, medians; the new plan's messages told by stamp, digest and version):", "",
                  "| grid | template -> first new guidance | node work before it left (guidance_out_seconds)"
                  " | wire overhead | of which template in (decode) / queue / guidance out | -> final guidance"
                  " | -> path"
                  " | node: stitching | node: launch + publish | node: whole plan |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in replan:
            lines.append(
                f"| {r['n']}x{r['n']} | {_ms(r['latency_s'])} | {_ms(r['node_before_s'])} |"
                f" {_ms(r['wire_s'])} | {_ms(r['wire_in_s'])} ({_ms(r['decode_seconds'])}) / {_ms(r['queue_seconds'])}"
                f" / {_ms(r['wire_out_s'])} |"
                f" {_ms(r['final_latency_s'])} | {_ms(r['path_latency_s'])} | {_ms(r['stitch_seconds'])} |"
                f" {_ms(r['publish_seconds'])} | {_ms(r['node_plan_s'])} |")
    if codec is not None:
        lines += ["", f"Guidance {codec['n']}x{codec['n']} ({codec['mbytes']:.1f} MB): encode {codec['encode_ms']:.1f}"
                  f" ms, decode {codec['decode_ms']:.1f} ms, CDR serialize {codec['serialize_ms']:.1f} ms,"
                  f" deserialize {codec['deserialize_ms']:.1f} ms."]
    if ctg:
        lines += ["", "| grid | cost-to-go one-ring (s) | characteristics (s) | brute force from every free cell (s) |"
                  " brute / characteristics | median rel. error one-ring | characteristics"
                  " | 90th percentile characteristics |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in ctg:
            star = "*" if r["scaled"] else ""
            lines.append(f"| {r['n']}x{r['n']} | {r['ring_s']:.2f} | {r['chars_s']:.3f} | {r['brute_s']:.1f}{star} |"
                         f" {r['brute_s'] / r['chars_s']:.0f} | {r['ring_err']:.1%} | {r['chars_err']:.1%} |"
                         f" {r['chars_p90']:.1%} |")
        lines += ["", "\\* timed on a 2000-point sample and scaled to all free cells."]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", type=int, default=[256, 512])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-ros", action="store_true", help="only the plan in this process (section 2) and section 4")
    ap.add_argument("--no-cost-to-go", action="store_true", help="skip section 4 (the brute force is slow)")
    ap.add_argument("--write", type=Path, default=None, help="also write the tables as markdown")
    ap.add_argument("--baseline", default=None, metavar="DIR",
                    help="with --no-ros: also plan with the hpf_planner of checkout DIR (git worktree add DIR REV),"
                         " in this process, interleaved re-plan by re-plan")
    ap.add_argument("--cpu", action="store_true",
                    help="with --no-ros: every clock of the plan (the solver's own included) reads CPU time"
                         " (time.process_time; the plan is single-threaded), steadier than wall time on a loaded"
                         " machine")
    args = ap.parse_args()
    if args.cpu:
        if not args.no_ros:
            ap.error("--cpu needs --no-ros (the node's latencies over DDS are wall time)")
        time.perf_counter = time.process_time  # the plan's stages, the solver's and the cost-to-go's seconds
    if args.baseline and not args.no_ros:
        ap.error("--baseline needs --no-ros (run the DDS section against a checkout with PYTHONPATH)")
    if args.no_ros:
        replan, codec = bench_bare(args.sizes, args.repeat, args.baseline), None
    else:
        replan, codec = bench_replan(args.sizes, args.repeat), bench_codec(512, 5)
    ctg = [] if args.no_cost_to_go else bench_cost_to_go(args.sizes)
    cmd = "python benchmarks/bench_replan.py " + " ".join(sys.argv[1:])
    text = _markdown(replan, codec, ctg, cmd)
    print(text)
    if args.write:
        args.write.write_text(text)


if __name__ == "__main__":
    main()
