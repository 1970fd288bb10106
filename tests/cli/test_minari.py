"""Minari through the real service: export with the CLI and the download route, load with
minari, import back (into another account) and get the same rows."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pandas as pd
import pytest

from tests.cli.conftest import EXAMPLE_CSV, Cli, account_key, assert_one_line_error
from tests.integration.jobs.harness import ADMIN_KEY

minari = pytest.importorskip("minari")


def _rows(cli: Cli, demo_id: str) -> pd.DataFrame:
    out = cli.home / f"{demo_id}.parquet"
    assert cli("demos", "download", demo_id, "-o", str(out)).exit_code == 0
    return pd.read_parquet(out)


def test_export_load_and_import_back(cli: Cli, tmp_path: Path, monkeypatch) -> None:
    cli.key = account_key(cli, "cli-minari")
    assert cli("demos", "import", str(EXAMPLE_CSV)).exit_code == 0
    demos = json.loads(cli("demos", "list", "--json").stdout)["data"]
    ids = [d["id"] for d in demos]
    root = tmp_path / "datasets"
    exported = cli("demos", "export", *ids, "--format", "minari", "-o", str(root), "--json")
    assert exported.exit_code == 0, exported.stderr
    assert json.loads(exported.stdout)["episodes"] == len(ids)

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    dataset = minari.load_dataset("persona/demonstrations-v0")
    assert dataset.total_episodes == len(ids)
    assert dataset.observation_space.shape == (5,) and dataset.action_space.shape == (1,)

    originals = {d["id"]: _rows(cli, d["id"]) for d in demos}
    cli.key = ADMIN_KEY
    cli.key = account_key(cli, "cli-minari-back")
    back = cli("demos", "import", "--format", "minari", str(root), "--json")
    assert back.exit_code == 0, back.stderr
    result = json.loads(back.stdout)
    assert (result["count"], result["new"]) == (len(ids), len(ids))
    drivers = {d["driver"]["name"] for d in result["drivers"]}
    assert drivers == {
        d["name"] for d in json.loads(cli("drivers", "list", "--json").stdout)["data"]
    }
    imported = [dem for entry in result["drivers"] for dem in entry["demonstrations"]]
    by_name = {d["name"]: d["id"] for d in demos}
    for dem in imported:
        original = originals[by_name[dem["name"]]]
        rows = _rows(cli, dem["id"])
        assert list(rows.columns) == list(original.columns)
        np.testing.assert_allclose(rows.to_numpy(), original.to_numpy(), atol=1e-6, equal_nan=True)


def test_the_download_route_gives_a_zipped_dataset(cli: Cli, tmp_path: Path, monkeypatch) -> None:
    cli.key = account_key(cli, "cli-minari-route")
    assert cli("demos", "import", str(EXAMPLE_CSV)).exit_code == 0
    demo_id = json.loads(cli("demos", "list", "--json").stdout)["data"][0]["id"]
    response = httpx.get(
        f"{cli.url}/v1/demonstrations/{demo_id}/download",
        params={"format": "minari"},
        headers={"Authorization": f"Bearer {cli.key}"},
    )
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/zip"
    root = tmp_path / "unzipped"
    zipfile.ZipFile(io.BytesIO(response.content)).extractall(root)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    assert minari.load_dataset(f"persona/{demo_id}-v0").total_episodes == 1
    # The zip itself imports (the CLI sends it as it is); the same content is not copied.
    saved = tmp_path / "one.zip"
    saved.write_bytes(response.content)
    again = json.loads(cli("demos", "import", str(saved), "--json").stdout)
    assert (again["count"], again["new"]) == (1, 0)
    assert again["drivers"][0]["demonstrations"][0]["id"] == demo_id


def test_unknown_formats_and_non_datasets_are_one_line(cli: Cli, tmp_path: Path) -> None:
    cli.key = account_key(cli, "cli-minari-mistakes")
    for command in (["export", "dem_x", "-o", str(tmp_path / "x")], ["download", "dem_x"]):
        result = cli("demos", *command, "--format", "npz")
        assert_one_line_error(result, "unknown format 'npz'", "parquet, csv, minari")
    bad = cli("demos", "import", "--format", "npz", str(EXAMPLE_CSV))
    assert_one_line_error(bad, "unknown format 'npz'", "csv, parquet, json, minari")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert_one_line_error(
        cli("demos", "import", "--format", "minari", str(empty)), "not a Minari dataset"
    )
    fake = tmp_path / "fake.zip"
    fake.write_bytes(b"PK not a zip")
    assert_one_line_error(cli("demos", "import", str(fake)), "422", "must be a zip")
    assert json.loads(cli("demos", "list", "--json").stdout)["count"] == 0
