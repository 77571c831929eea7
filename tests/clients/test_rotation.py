"""The client's choice of instance, without zenoh: balance policies, shunning, the hedge delay."""

from __future__ import annotations

import random
from collections import Counter

import pytest

from pickgraph.clients.rotation import HEDGE_FACTOR, HEDGE_MIN_S, Rotation


def fleet(balance: str, *names: str) -> Rotation:
    rotation = Rotation(balance, random.Random(0))  # type: ignore[arg-type]
    for name in names:
        rotation.saw_token(name, alive=True)
    return rotation


def test_round_robin_takes_each_live_instance_in_turn_and_skips_the_passed():
    rotation = fleet("round_robin", "alpha", "beta", "gamma")
    assert Counter(rotation.choose(set()) for _ in range(300)) == {"alpha": 100, "beta": 100, "gamma": 100}
    assert {rotation.choose({"alpha"}) for _ in range(10)} == {"beta", "gamma"}
    assert rotation.choose({"alpha", "beta", "gamma"}) is None


def test_a_shunned_instance_is_left_out_until_its_token_is_seen_again():
    rotation = fleet("round_robin", "alpha", "beta")
    rotation.shun("alpha")
    assert {rotation.choose(set()) for _ in range(10)} == {"beta"}
    assert rotation.choose({"beta"}) == "alpha"  # nothing else left: better a doubtful one than none
    rotation.saw_token("alpha", alive=True)  # declared again (a healed link)
    assert {rotation.choose(set()) for _ in range(10)} == {"alpha", "beta"}
    rotation.shun("omega")  # not live: nothing to leave out
    assert rotation.shunned() == set()


def test_shared_asks_the_shared_key_unless_someone_is_shunned():
    rotation = fleet("shared", "alpha", "beta")
    assert rotation.choose(set()) is None
    rotation.shun("beta")
    assert rotation.choose(set()) == "alpha"  # zenoh might route the shared key to beta
    assert rotation.choose({"alpha"}) == "beta"


def test_least_loaded_weighs_reports_and_own_requests_under_way():
    rotation = fleet("least_loaded", "alpha", "beta")
    rotation.saw_load("beta", 9.0, interval_s=60.0)
    assert Counter(rotation.choose(set()) for _ in range(2000))["beta"] < 0.03 * 2000
    rotation.saw_load("beta", 0.0, interval_s=60.0)
    for _ in range(9):
        rotation.started("alpha")  # nine of this client's own requests under way on alpha
    assert Counter(rotation.choose(set()) for _ in range(2000))["alpha"] < 0.03 * 2000
    for _ in range(9):
        rotation.finished("alpha")
    assert 0.4 * 2000 < Counter(rotation.choose(set()) for _ in range(2000))["alpha"] < 0.6 * 2000


def test_a_lost_token_drops_the_instance_and_its_load():
    rotation = fleet("least_loaded", "alpha", "beta")
    rotation.saw_load("alpha", 1.0, interval_s=60.0)
    rotation.saw_token("alpha", alive=False)
    assert rotation.instances() == ["beta"] and rotation.load_of("alpha") is None


def test_the_hedge_delay_follows_the_median_answer_within_its_bounds():
    rotation = fleet("round_robin", "alpha")
    assert rotation.hedge_delay(timeout=2.0) == HEDGE_MIN_S  # nothing answered yet
    for seconds in (0.1, 0.1, 0.1, 5.0):  # one slow answer does not move the median
        rotation.answered_in(seconds)
    assert rotation.hedge_delay(timeout=2.0) == pytest.approx(HEDGE_FACTOR * 0.1)
    assert rotation.hedge_delay(timeout=0.5) == 0.25  # at most half the timeout


def test_an_unknown_balance_is_refused():
    with pytest.raises(ValueError, match="round_robin, least_loaded, shared"):
        Rotation("random")  # type: ignore[arg-type]
