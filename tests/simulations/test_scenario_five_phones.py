"""The user's test of the README in a size `make test` runs: five phones in park1 written with the
scenario plugin's fixtures, Alice asks, Bob is killed mid-look, a late joiner arrives. With 3 photos
a seat (a quick run) guidance has too little overlap to succeed, so this checks the faults and the
ground-truth bookkeeping; tests/simulations/test_scenario_phones.py (opt-in, --scenario-slow) is the
full-size one that asserts three successes by ground truth."""

import pytest

pytestmark = [pytest.mark.network, pytest.mark.slow]


def test_five_phones_one_killed_mid_look(phones):
    s = phones(["bob", "carol", "dan", "eve", "alice"], photos_per_seat=3, max_features=600, guidance_max_steps=2)
    s.wait("complete")
    s.look("alice")                                        # Alice asks about her photo
    s.when("first_step:bob", lambda: s.kill("bob"))        # Bob is killed mid-look
    s.join("frank")                                        # a late joiner arrives
    s.wait("look_done")
    s.wait("agree")
    r = s.results()
    assert s.proc("bob").proc.returncode == -9             # killed, and not awaited by the look
    assert {a["peer"] for a in r["per_responder"] if a["answered"]} == {"carol", "dan", "eve"}
    assert r["judged"] == 3 and r["false_claims"] == 0     # every answer judged by ground truth
    assert r["agree"] and r["photos"] == 18                # every replica agrees, frank's photos too
