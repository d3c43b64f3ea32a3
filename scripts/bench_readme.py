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
]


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
    (ROOT / "README.md").write_text("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
