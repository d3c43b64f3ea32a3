"""Assemble benchmarks/README.md from each benchmark's measured-table file.

Usage: ``.venv/bin/python scripts/bench_readme.py`` (after a benchmark rewrote its .md file).
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "benchmarks"
PARTS = [
    ("solver.md", "bench_solver.py", "Solver speed: drift-aware vs plain harmonic vs red-black SOR vs scipy direct"),
    ("replan.md", "bench_replan.py", "Planner node: replan latency, cost-to-go maps vs brute force"),
    ("codec.md", "bench_codec.py", "Codecs: numpy-buffer PointCloud2 vs a Python-list baseline"),
    ("path_quality.md", "bench_path_quality.py", "Path quality: every planner, one evaluator, flown"),
    ("margin.md", "bench_margin.py", "Clearance margin: its cost against the solve, the flown clearance it buys"),
    ("time_varying.md", "bench_time_varying.py",
     "Planning through the forecast's time: every breakaway mode against a time-dependent optimum, flown"),
    ("mission.md", "bench_mission.py", "Mission runtime: lockstep and free-running, one process and --processes"),
]

#: heading of the README section on benchmarks/mutation_check.py, carried over when the page is rebuilt
MUTATION_SECTION = "## Mutation check:"


def main() -> None:
    """Write benchmarks/README.md."""
    out = [
        "# Benchmarks",
        "",
        "Each script runs its baselines side by side in the same run (these machines are noisy: read the",
        "ratios) and writes the measured table into its own markdown file; this page gathers them",
        "(`.venv/bin/python scripts/bench_readme.py`). `bench_vehicle.py` prints the flown-vs-kinematic",
        "table of docs/vehicle.md. No benchmark is a test: the test suite asserts no timings.",
        "",
    ]
    for md, script, title in PARTS:
        body = (ROOT / md).read_text().strip().splitlines()
        if body and body[0].startswith("# "):
            body = body[1:]
        out += [f"## {title}", "", f"Script: `benchmarks/{script}`; table file: `benchmarks/{md}`.", ""]
        out += ["#" + line if line.startswith("#") else line for line in body]
        out.append("")
    # the mutation check's section (no table file: it is documented here only); kept from the current README
    old = (ROOT / "README.md").read_text() if (ROOT / "README.md").exists() else ""
    start = old.find(MUTATION_SECTION)
    if start >= 0:
        end = old.find("\n## ", start + 1)
        out += old[start : end if end >= 0 else len(old)].rstrip("\n").splitlines() + [""]
    (ROOT / "README.md").write_text("\n".join(out).rstrip("\n") + "\n")


if __name__ == "__main__":
    main()
