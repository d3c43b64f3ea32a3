"""Liveness: a peer's heartbeat on the consumer's steady clock (ROS-free, the clock passed in)."""

from __future__ import annotations

import pytest
from hpf_common.liveness import Beat, Liveness, new_instance_id


def test_fresh_until_the_timeout_then_lost_then_back() -> None:
    live = Liveness(0.75)
    assert not live.alive(0.0) and live.instance == "" and live.age_s(0.0) == float("inf")
    assert live.beat(Beat("planner_node", "A", "g1", 1), 10.0) == "appeared"
    assert live.alive(10.75) and not live.alive(10.7501)  # at the bound still alive, past it lost
    assert live.output == "g1" and live.since == 10.0
    assert live.beat(Beat("planner_node", "A", "g1", 2), 10.5) == ""  # fresh: nothing to report
    assert not live.check(11.3)  # lost, and remembered
    assert live.beat(Beat("planner_node", "A", "g2", 3), 11.4) == "back"  # the same instance after a loss
    assert live.since == 10.0 and live.restarts == 0


def test_a_new_instance_is_a_restart_even_without_a_gap() -> None:
    live = Liveness(1.0)
    live.beat(Beat("planner_node", "A"), 0.0)
    assert live.beat(Beat("planner_node", "B"), 0.1) == "restarted"
    assert live.since == 0.1 and live.restarts == 1 and live.instance == "B"


def test_instance_ids_differ_and_bad_timeouts_are_refused() -> None:
    assert len({new_instance_id() for _ in range(100)}) == 100
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="timeout_s"):
            Liveness(bad)
