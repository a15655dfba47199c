"""Fixtures of the agents tests: a tiny protocol (few seeds, short episodes) the leaderboard ranks
as the real one, and a private HMAC key for the leaderboard cache."""

import pytest


@pytest.fixture(autouse=True)
def _private_cache_key(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("GSOM_ENV_CACHE_KEY", str(tmp_path_factory.getbasetemp() / "leaderboard-cache.key"))


TINY_LENGTHS = {
    "sugiyama22": {"in_range": (245.0,), "out_of_range": (300.0,)},
    "paper600": {"in_range": (600.0,), "out_of_range": ()},
    "hetero": {"in_range": (440.0,), "out_of_range": ()},
}


@pytest.fixture
def tiny_protocol(monkeypatch):
    """The protocol with 2 test seeds, one or two ring lengths per task and 200 control steps after a 10 s
    warm-up: what the leaderboard treats as the protocol (entries ranked, not previews) in these tests."""
    import agents.evaluate as ev
    import agents.protocol as P

    monkeypatch.setattr(P, "TEST_SEEDS", (1000, 1001))
    monkeypatch.setattr(P, "LENGTHS", TINY_LENGTHS)
    monkeypatch.setattr(ev, "FORCED_CONFIG", {**ev.FORCED_CONFIG, "control_steps": 200, "warmup_s": 10.0})
    return P
