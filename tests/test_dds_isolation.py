"""DDS isolation on a shared host: a domain that a participant of this host holds is seen as
in use, and neither the learner's own simulators nor the tests' fixture take it."""

from __future__ import annotations

import random

import rclpy  # noqa: F401 - a missing rclpy fails the DDS tier loudly, never skips it

from tests.waiting import wait_for
from vibr_interface import dds
from vibr_interface.dds import claimed_domain, domain_in_use, free_domain_id


def test_a_domain_a_participant_holds_is_in_use_and_passed_over(ros_env):
    # The seed whose shuffle would pick a domain nobody holds now: the one to occupy.
    seed = next(s for s in range(100) if not domain_in_use(_first_choice(s)))
    held = _first_choice(seed)
    assert free_domain_id(random.Random(seed)) == held
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=held)
    try:
        node = rclpy.create_node("domain_holder", context=context)
        wait_for(lambda: domain_in_use(held), 10, f"the participant to hold domain {held}'s ports")
        assert free_domain_id(random.Random(seed)) != held
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    wait_for(lambda: not domain_in_use(held), 10, f"domain {held}'s ports to be released")


def _first_choice(seed: int) -> int:
    """The domain ``free_domain_id(random.Random(seed))`` tries first."""
    candidates = list(range(101, 201))
    random.Random(seed).shuffle(candidates)
    return candidates[0]


def test_claims_of_one_process_never_share_a_domain():
    # A grid's jobs claim before any of them binds a port: the same shuffle must still give
    # each its own domain, and a released one can be claimed again.
    with claimed_domain(random.Random(7)) as first, claimed_domain(random.Random(7)) as second:
        assert first != second
        assert 101 <= first <= 200 and 101 <= second <= 200
        assert {first, second} <= dds._CLAIMED
    assert not {first, second} & dds._CLAIMED
