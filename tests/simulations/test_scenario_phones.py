"""The user's test the harness is for, with the fixtures of its pytest plugin: five phones in park1,
Alice asks, Bob is killed half way, a late joiner arrives; at least three guided to success (by
the world's ground truth), no false claim, every replica agrees. The configuration is the demo's
(each seat's whole share of park1, 2000 features; Alice on the last seat)."""

import pytest

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.scenario_slow]


def test_five_phones_alice_asks_bob_killed_half_way(phones):
    s = phones(["bob", "carol", "dan", "eve", "alice"], scene="park1", photos_per_seat=15, max_features=2000,
               seats=6, wait_timeout_s=900)
    s.wait("complete")
    s.look("alice")                                        # Alice asks
    s.when("first_step:bob", lambda: s.kill("bob"))        # kill Bob half way
    s.join("frank")                                        # a late joiner arrives
    s.wait("look_done")
    s.wait("agree")
    r = s.results()
    assert r["successes"] >= 3, r["per_responder"]        # by ground truth
    assert r["false_claims"] == 0
    assert r["agree"]                                      # every replica agrees
