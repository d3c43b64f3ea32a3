"""Drift-aware harmonic potential field planner.

PDE solver, navigation, cost, breakaway switching, planner node, hpf-plan.
"""
