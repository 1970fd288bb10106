"""Controller files written by every past format version still load and act the same.

The files in ``golden/`` are the bytes old services stored, written by the artifact code of
their own time (``golden/make_golden.py`` says how); ``golden/expected.json`` holds what that
old code computed on fixed states. Today's reader must give the same numbers.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from service.irl.artifact import READABLE_VERSIONS, Controller, DelayedController

GOLDEN = Path(__file__).resolve().parent / "golden"
EXPECTED = json.loads((GOLDEN / "expected.json").read_text())
STATES = np.array(EXPECTED["states"], float)
ARTIFACTS: dict[str, dict] = EXPECTED["artifacts"]


def _stored_version(data: bytes) -> int:
    header = np.load(io.BytesIO(data), allow_pickle=False)["__header__"]
    return int(json.loads(bytes(header).decode())["version"])


def test_every_readable_version_has_golden_files():
    assert {entry["version"] for entry in ARTIFACTS.values()} == set(READABLE_VERSIONS)


@pytest.mark.parametrize("file_name", sorted(ARTIFACTS))
def test_a_past_artifact_loads_and_acts_as_when_it_was_written(file_name):
    entry = ARTIFACTS[file_name]
    data = (GOLDEN / file_name).read_bytes()
    assert _stored_version(data) == entry["version"]  # the file really is that old format
    ctrl = Controller.from_bytes(data)
    u = ctrl.act_batch(STATES[:, 0], STATES[:, 1], STATES[:, 2], STATES[:, 3])
    np.testing.assert_allclose(u, entry["act"], rtol=1e-12, atol=1e-12)
    for row, expected in zip(STATES, entry["act"], strict=True):
        gap = None if np.isnan(row[0]) else float(row[0])
        leader = None if np.isnan(row[2]) else float(row[2])
        assert ctrl.act(gap, float(row[1]), leader, float(row[3])) == pytest.approx(
            expected, rel=1e-12, abs=1e-12
        )


@pytest.mark.parametrize("file_name", sorted(n for n in ARTIFACTS if "delay" not in n))
def test_artifacts_without_a_delay_drive_without_one(file_name):
    ctrl = Controller.load(GOLDEN / file_name)
    assert ctrl.reaction_delay_s == 0.0 and ctrl.driven(0.1) is ctrl


def test_a_version_3_delay_is_read_and_applied():
    ctrl = Controller.load(GOLDEN / "v3_idm_delay.npz")
    assert ctrl.reaction_delay_s == pytest.approx(0.4)
    driven = ctrl.driven(0.1)
    assert isinstance(driven, DelayedController)


def test_a_version_2_blend_is_read():
    ctrl = Controller.load(GOLDEN / "v2_qpolicy_blend.npz")
    assert ctrl.meta["blend"]["policy_weight"] == pytest.approx(0.6)
