import numpy as np
import pytest

from service.irl import Controller, fit


@pytest.fixture(scope="module")
def controllers(episode):
    return {
        "gbirl": fit(
            "gbirl", [episode], {"n_patterns": 300, "restarts": 2, "refine": 1, "outer_steps": 1}
        ).controller,
        "idm": fit(
            "idm", [episode], {"iterations": 3, "population": 32, "search_restarts": 1}
        ).controller,
        "idm_default": fit("idm_default", [episode]).controller,
        "bc": fit("bc", [episode], {"epochs": 30}).controller,
    }


@pytest.mark.slow
def test_round_trip_identical_behaviour(controllers, tmp_path):
    rng = np.random.default_rng(0)
    s, v = rng.uniform(2, 40, 50), rng.uniform(0, 15, 50)
    vl, ap = rng.uniform(0, 15, 50), rng.uniform(-2, 2, 50)
    for name, c in controllers.items():
        blob = c.to_bytes()
        c2 = Controller.from_bytes(blob)
        assert c2.algorithm == c.algorithm and c2.parameters == c.parameters
        np.testing.assert_array_equal(c.act_batch(s, v, vl, ap), c2.act_batch(s, v, vl, ap))
        path = tmp_path / f"{name}.npz"
        c.save(path)
        c3 = Controller.load(path)
        assert c3.act(10.0, 5.0, 5.0) == c.act(10.0, 5.0, 5.0)
        u_free = c.act(None, 5.0, None)
        assert np.isfinite(u_free) and -9.0 <= u_free <= 3.0
        assert all({"value", "unit"} <= set(p) for p in c.parameters.values())


@pytest.mark.slow
def test_unknown_format_refused(controllers):
    import io
    import json

    with pytest.raises(ValueError):
        Controller.from_bytes(b"definitely not a controller")
    buf = io.BytesIO()
    np.savez(buf, x=np.zeros(3))
    with pytest.raises(ValueError):
        Controller.from_bytes(buf.getvalue())
    head = controllers["idm"].header()
    head["version"] = 999
    buf = io.BytesIO()
    np.savez(buf, __header__=np.frombuffer(json.dumps(head).encode(), dtype=np.uint8))
    with pytest.raises(ValueError, match="version"):
        Controller.from_bytes(buf.getvalue())
