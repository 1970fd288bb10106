"""The session pool's per-step bookkeeping: rate limits and the last-used time."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest

from service.domain.sessions import LiveSession, SessionPool, TokenBucket
from service.errors import TooManyRequests


def test_a_bucket_refills_from_the_reading_it_is_given() -> None:
    bucket = TokenBucket(rate=10, burst=10)
    start = bucket.stamp
    assert bucket.take(10, start) and not bucket.take(1, start)
    assert bucket.take(5, start + 0.5)  # 0.5 s later: 5 tokens back
    assert not bucket.take(1, start + 0.5)


def test_messages_and_steps_are_limited_per_account() -> None:
    pool = SessionPool(
        max_sessions=2,
        idle_timeout_s=60,
        startup_timeout_s=5,
        messages_per_s=1e-6,
        messages_burst=3,
        steps_per_s=1e-6,
        steps_burst=1000,
    )
    pool._limit("alice", 600)
    with pytest.raises(TooManyRequests, match="simulation steps per second"):
        pool._limit("alice", 600)  # the message is spent, the steps are not there
    pool._limit("alice", 400)
    with pytest.raises(TooManyRequests, match="step messages per second"):
        pool._limit("alice", 1)
    pool._limit("bob", 1000)  # another account has its own buckets


def test_last_used_at_is_the_wall_clock_of_the_last_touch() -> None:
    session = LiveSession(
        id="ses_x",
        account_id="a",
        scenario="s",
        seed=None,
        step_length=0.1,
        driver_id=None,
        handle=None,
    )
    before = datetime.now(UTC)
    session.touch()
    assert before <= session.last_used_at <= datetime.now(UTC)
    assert session.public()["last_used_at"] == session.last_used_at
