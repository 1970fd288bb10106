"""The domain's one list of job kinds, and what the executors rely on about it."""

from __future__ import annotations

import pickle
import typing

import pytest

from service.domain.kinds import KINDS, JobRequest
from service.jobs.kinds import JobKind, KindRegistry


def test_the_union_and_the_registry_name_the_same_kinds() -> None:
    union, *_ = typing.get_args(JobRequest)
    models = set(typing.get_args(union))
    assert models == {kind.request_model for kind in KINDS}
    for kind in KINDS:
        # The union's discriminator: each model's kind field is the literal of its name.
        field = kind.request_model.model_fields["kind"]
        assert typing.get_args(field.annotation) == (kind.name,)


def test_the_registry_reaches_a_job_process_by_reference() -> None:
    # Spawned processes and Ray tasks receive the registry pickled inside the AttemptSpec.
    data = pickle.dumps(KINDS)
    assert len(data) < 2000  # names of functions and classes, not their code
    again = pickle.loads(data)
    assert again.names() == KINDS.names()
    assert again.get("train").run is KINDS.get("train").run


def test_a_kind_listed_twice_is_refused() -> None:
    train = KINDS.get("train")
    with pytest.raises(ValueError, match="listed twice"):
        KindRegistry([train, JobKind(**{**train.__dict__})])
