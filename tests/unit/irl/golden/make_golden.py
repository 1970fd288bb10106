"""How the golden controller artifacts beside this file were made (run once; not by the tests).

Each past format version is written by the artifact writer *of its own time*: the library
``service/irl`` is exported from the last commit that wrote that version into a scratch
directory and imported from there in a subprocess, so the files hold exactly the bytes an old
service stored. That same old code computes ``act_batch`` on the fixed states below and the
numbers go to ``expected.json``; the test loads the checked-in files with today's reader and
must reproduce them. Regenerating is only needed for a new format version: add a row to
``WRITERS`` (never change an existing one) and run, from the repository root,

    python tests/unit/irl/golden/make_golden.py
"""

from __future__ import annotations

import json
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

HERE = Path(__file__).resolve().parent

# format version -> the last commit whose service/irl/artifact.py wrote that version
WRITERS = {
    1: "ced60f75f7648e0bbd7e9a36e9828e5f18ba323a",
    2: "4c04d139890558e272ace97eafb970054ebb4bcf",
    3: "1f619c68159cf014a9bc5b7add9446ae43af8c10",
}

# gap [m], speed [m/s], leader speed [m/s], previous accel [m/s^2]; the NaN rows have no
# leader (free road), the 1.5 m gap trips the safety envelope.
STATES = [
    [30.0, 12.0, 12.5, 0.0],
    [12.0, 8.0, 8.5, 0.3],
    [50.0, 20.0, 15.0, -0.5],
    [1.5, 6.0, 2.0, 0.0],
    [float("nan"), 10.0, float("nan"), 0.0],
]

# Runs inside the old library; prints {name: {"bytes_hex": ..., "act": [...]}}.
WRITER_SCRIPT = r"""
import json, sys
import numpy as np
from service.irl import artifact
from service.irl.artifact import Controller
from service.irl.basis import BasisSpec, Standardizer

version = int(sys.argv[1])
states = np.array(json.loads(sys.argv[2]), float)
assert artifact.VERSION == version, (artifact.VERSION, version)
intent = {"v0": 28.0, "T": 1.4, "s0": 2.0, "a": 1.2, "b": 2.0}
param = lambda value, unit: {"value": value, "unit": unit}
safety = {"min_gap": 2.0, "urgent_decel": 6.0}
free_road = {"s0": 2.0, "T": 1.4, "v_free": 28.0}


def qpolicy(extra_meta):
    spec = BasisSpec(n_x=4, state_names=("gap", "speed", "leader_speed", "prev_accel"),
                     control_names=("accel",))
    rng = np.random.default_rng(17)
    W = rng.normal(0.0, 0.3, spec.size)
    W[spec.term_names().index("accel^2")] = 1.0  # a convex Q in the control
    std = Standardizer(np.array([25.0, 12.0, 12.0, 0.0]), np.array([10.0, 5.0, 5.0, 1.0]),
                       np.array([2.0]))
    meta = {"basis": spec.to_dict(), "standardization": std.to_dict(), "safety": safety,
            "free_road": free_road, "policy_box": {"min_accel": -6.0, "max_accel": 2.5}}
    meta.update(extra_meta)
    return Controller("gbirl", "qpolicy", {}, {"W": W}, meta)


def idm(extra_meta):
    units = {"v0": "m/s", "T": "s", "s0": "m", "a": "m/s^2", "b": "m/s^2"}
    params = {k: param(v, units[k]) for k, v in intent.items()}
    return Controller("idm", "idm", params, {}, {"free_road": free_road, **extra_meta})


def mlp():
    rng = np.random.default_rng(18)
    arrays = {"w0": rng.normal(0, 0.5, (4, 8)), "b0": rng.normal(0, 0.1, 8),
              "w1": rng.normal(0, 0.5, (8, 1)), "b1": rng.normal(0, 0.1, 1),
              "in_mean": np.array([25.0, 12.0, 12.0, 0.0]),
              "in_scale": np.array([10.0, 5.0, 5.0, 1.0])}
    meta = {"layers": 2, "out_scale": 2.0, "safety": safety, "free_road": free_road}
    return Controller("bc", "mlp", {}, arrays, meta)


made = {"qpolicy": qpolicy({}), "idm": idm({}), "mlp": mlp()}
if version >= 2:
    made["qpolicy_blend"] = qpolicy({"blend": {"policy_weight": 0.6, "intent": intent}})
if version >= 3:
    made["idm_delay"] = idm({"reaction_delay_s": 0.4})
out = {}
for name, ctrl in made.items():
    u = ctrl.act_batch(states[:, 0], states[:, 1], states[:, 2], states[:, 3])
    out[name] = {"bytes_hex": ctrl.to_bytes().hex(), "act": [float(a) for a in u]}
print(json.dumps(out))
"""


def _export_library(commit: str, into: Path) -> None:
    archive = subprocess.run(
        ["git", "archive", commit, "service/irl"], check=True, capture_output=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    (into / "service" / "__init__.py").write_text("")


def main() -> None:
    expected: dict[str, dict[str, object]] = {}
    for version, commit in WRITERS.items():
        with tempfile.TemporaryDirectory() as scratch:
            _export_library(commit, Path(scratch))
            run = subprocess.run(
                [sys.executable, "-c", WRITER_SCRIPT, str(version), json.dumps(STATES)],
                check=True,
                capture_output=True,
                text=True,
                cwd=scratch,
                env={"PYTHONPATH": scratch, "PATH": "/usr/bin:/bin"},
            )
        for name, made in json.loads(run.stdout).items():
            file_name = f"v{version}_{name}.npz"
            (HERE / file_name).write_bytes(bytes.fromhex(str(made["bytes_hex"])))
            expected[file_name] = {"version": version, "commit": commit, "act": made["act"]}
    document = {"states": STATES, "artifacts": expected}
    (HERE / "expected.json").write_text(json.dumps(document, indent=1) + "\n")


if __name__ == "__main__":
    main()
