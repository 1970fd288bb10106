"""The remembered accounts of working keys (``KeyCache``): what is cached, for how long, and
that a revocation can never be undone by a lookup that raced it."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from service.domain import accounts
from service.domain.accounts import KeyCache
from service.errors import Unauthorized
from service.storage.models import Account


class _Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class _FakeReads:
    """Stands in for the database read: counts lookups and answers from a dict of keys."""

    def __init__(self, working: dict[str, Account]) -> None:
        self.working = working
        self.reads = 0

    @contextmanager
    def __call__(self) -> Iterator[str]:
        self.reads += 1
        yield "db"


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> _Clock:
    clock = _Clock()
    monkeypatch.setattr(accounts.time, "monotonic", clock)
    return clock


@pytest.fixture
def reads(monkeypatch: pytest.MonkeyPatch) -> _FakeReads:
    alice = Account(id="acc_alice", name="alice", is_admin=False)
    fake = _FakeReads({accounts.hash_key("pk_alice"): alice})

    def account_of_hash(db: str, key_hash: str) -> Account:
        assert db == "db"
        if key_hash not in fake.working:
            raise Unauthorized("unknown or revoked API key")
        return fake.working[key_hash]

    monkeypatch.setattr(accounts, "_account_of_hash", account_of_hash)
    return fake


def test_a_working_key_is_read_once_per_lifetime(clock: _Clock, reads: _FakeReads) -> None:
    cache = KeyCache(2.0)
    assert cache.cached("pk_alice") is None
    assert cache.authenticate(reads, "pk_alice").name == "alice"
    assert cache.authenticate(reads, "pk_alice").name == "alice"
    assert cache.cached("pk_alice") is not None
    assert reads.reads == 1
    clock.now += 2.01  # expired: read again
    assert cache.cached("pk_alice") is None
    cache.authenticate(reads, "pk_alice")
    assert reads.reads == 2


def test_unknown_and_missing_keys_are_never_remembered(clock: _Clock, reads: _FakeReads) -> None:
    cache = KeyCache(2.0)
    for _ in range(3):
        with pytest.raises(Unauthorized, match="unknown or revoked"):
            cache.authenticate(reads, "pk_nobody")
    assert reads.reads == 3
    for missing in (None, ""):
        with pytest.raises(Unauthorized, match="missing API key"):
            cache.cached(missing)
        with pytest.raises(Unauthorized, match="missing API key"):
            cache.authenticate(reads, missing)
    assert reads.reads == 3  # a missing key never reaches the database


def test_forget_revokes_at_once(clock: _Clock, reads: _FakeReads) -> None:
    cache = KeyCache(60.0)
    cache.authenticate(reads, "pk_alice")
    reads.working.clear()  # the revocation committed
    cache.forget(accounts.hash_key("pk_alice"))
    with pytest.raises(Unauthorized):
        cache.authenticate(reads, "pk_alice")


def test_a_lookup_that_raced_a_revocation_is_not_remembered(
    clock: _Clock, reads: _FakeReads
) -> None:
    cache = KeyCache(60.0)
    key_hash = accounts.hash_key("pk_alice")
    # The lookup reads the key as working, then the revocation commits and forgets it, then
    # the lookup would store what it read: it must not.
    account, seen_hash, generation = cache._lookup("pk_alice")
    assert account is None and seen_hash == key_hash
    cache.forget(key_hash)
    cache._remember(key_hash, reads.working[key_hash], generation)
    assert cache.cached("pk_alice") is None


def test_zero_lifetime_looks_every_request_up(clock: _Clock, reads: _FakeReads) -> None:
    cache = KeyCache(0.0)
    for _ in range(3):
        cache.authenticate(reads, "pk_alice")
    assert reads.reads == 3 and cache.cached("pk_alice") is None


def test_the_cache_is_bounded_least_recently_used_out(clock: _Clock, reads: _FakeReads) -> None:
    keys = [f"pk_{i}" for i in range(5)]
    for i, key in enumerate(keys):
        reads.working[accounts.hash_key(key)] = Account(id=f"acc_{i}", name=key, is_admin=False)
    cache = KeyCache(60.0, max_entries=3)
    for key in keys[:3]:
        cache.authenticate(reads, key)
    cache.authenticate(reads, keys[0])  # most recently used now
    cache.authenticate(reads, keys[3])  # pushes out keys[1]
    assert cache.cached(keys[1]) is None
    assert all(cache.cached(k) is not None for k in (keys[0], keys[2], keys[3]))
    assert len(cache._entries) == 3
