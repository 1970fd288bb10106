"""The benchmark record renders every benchmark's JSON, and a failed one, as Markdown."""

from __future__ import annotations

from service.bench.record import markdown


def test_markdown_renders_each_benchmark() -> None:
    results = {
        "machine": {
            "cpu": "x",
            "cores": 2,
            "memory_gib": 24.0,
            "python": "3.11",
            "system": "Linux",
        },
        "date": "2026-12-12",
        "runs": {
            "sim": {
                "command": "persona bench sim --json",
                "seconds": 1.0,
                "result": {
                    "steps_per_s": {"libsumo": 4000.0, "traci": 1500.0},
                    "ratios": {"session_vs_libsumo": 0.9},
                    "targets": {"session_vs_libsumo": 0.8},
                },
            },
            "vdp": {
                "command": "persona bench vdp --json",
                "seconds": 1.0,
                "result": {
                    "rl": {"iterations": 114, "final_state_norm": 1.7e-4, "max_abs_u": 3.6},
                    "irl": {"state_rmse": 1e-3, "control_rmse": 2e-3},
                },
            },
            "realdata:ring.csv": {
                "command": "c",
                "seconds": 1.0,
                "result": {
                    "episodes": 19,
                    "closed_loop": "numpy",
                    "algorithms": {"gbirl": {"median_spacing_rmspe": 0.2}},
                    "reference_protocol": {
                        "idm_calibrated_median_spacing_rmspe": 0.222,
                        "idm_default_median_spacing_rmspe": 0.28,
                    },
                    "idm_calibrated_at_least_reference": True,
                    "cross_episode": {
                        "folds": 3,
                        "algorithms": {"idm_calibrated": {"median_spacing_rmspe": 0.25}},
                        "paired_with_idm_calibrated": {
                            "gbirl": {
                                "better": 21,
                                "worse": 19,
                                "ratio_of_medians": 1.016,
                                "median_log_ratio": -0.018,
                                "mean_log_ratio": 0.01,
                            }
                        },
                    },
                },
            },
            "api": {
                "command": "c",
                "seconds": 1.0,
                "result": {
                    "concurrency": 16,
                    "server": "one uvicorn process",
                    "endpoints": {
                        "health": {
                            "requests_per_s": 600.0,
                            "errors": 0,
                            "latency_ms": {"p50": 1.0, "p95": 2.0, "p99": 3.0},
                        }
                    },
                },
            },
            "jobs:local": {
                "command": "c",
                "seconds": 1.0,
                "result": {
                    "jobs_per_s_1": 0.2,
                    "jobs_per_s_2": 0.38,
                    "ratio": 1.9,
                    "machine_parallel_ratio": 1.95,
                    "loadavg_1m": 0.3,
                },
            },
            "jobs:ray": {
                "command": "c",
                "seconds": 1.0,
                "result": {
                    "jobs_per_s_1": 1.0,
                    "jobs_per_s_2": 1.8,
                    "ratio": 1.8,
                    "machine_parallel_ratio": 1.7,
                    "loadavg_1m": 1.1,
                    "rounds": [
                        {"ratio": 1.5, "machine_parallel_ratio": 1.2},
                        {"ratio": 1.8, "machine_parallel_ratio": 1.7},
                    ],
                },
            },
            "personas": {"command": "c", "seconds": 1.0, "error": "Traceback: boom"},
        },
    }
    text = markdown(results)
    for heading in (
        "## sim",
        "## vdp",
        "## realdata:ring.csv",
        "## api",
        "## jobs:local",
        "## personas",
    ):
        assert heading in text
    assert "| gbirl | 0.2 |" in text and "boom" in text and "114" in text
    assert "calibrated IDM 0.222" in text and "at least as good: yes" in text
    assert "each round's ratio: 1.5 (machine 1.2), 1.8 (machine 1.7)" in text
    assert "Cross-episode protocol (3 folds" in text and "| idm_calibrated | 0.25 |" in text
    assert "episode by episode" in text and "| gbirl | 21 | 19 | 1.016 | -0.018 | 0.01 |" in text
