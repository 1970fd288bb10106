"""Each command of the CLI, and each mistake the issue listed: exit code, one line, no
traceback."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from tests.cli.conftest import EXAMPLE_CSV, Cli, account_key, assert_one_line_error
from tests.integration.jobs.harness import idm_follower_csv


def _driver(cli: Cli, name: str) -> str:
    made = cli("drivers", "create", name)
    assert made.exit_code == 0, made.stderr
    return made.stdout.strip()


def test_a_driver_name_is_taken_once(cli: Cli) -> None:
    cli.key = account_key(cli, "cli-names")
    first = _driver(cli, "alice")
    assert_one_line_error(cli("drivers", "create", "alice"), "already exists", first)
    listed = cli("drivers", "list", "--json")
    assert [d["id"] for d in json.loads(listed.stdout)["data"]] == [first]


def test_import_twice_stores_once_and_says_how_many_were_new(cli: Cli) -> None:
    cli.key = account_key(cli, "cli-import")
    first = cli("demos", "import", str(EXAMPLE_CSV))
    assert first.exit_code == 0, first.stderr
    assert "4 demonstrations: 4 new" in first.stdout
    again = cli("demos", "import", str(EXAMPLE_CSV), "--json")
    summary = json.loads(again.stdout)
    assert (summary["count"], summary["new"]) == (4, 0)
    text = cli("demos", "import", str(EXAMPLE_CSV))
    assert "0 new, 4 already stored" in text.stdout
    # Ids are printed whole (no wrapping or ellipsis at 80 columns): they can be pasted.
    listed = cli("demos", "list")
    ids = [d["id"] for d in json.loads(cli("demos", "list", "--json").stdout)["data"]]
    assert len(ids) == 4
    for demo_id in ids:
        assert demo_id in listed.stdout
    # Uploading one episode's content again to its driver is the existing demonstration.
    calm = cli("demos", "list", "--driver", "calm", "--json")
    demo_id = json.loads(calm.stdout)["data"][0]["id"]
    exported = cli.home / "calm.parquet"
    assert cli("demos", "download", demo_id[:8], "-o", str(exported)).exit_code == 0
    uploaded = cli("demos", "upload", "calm", str(exported))
    assert uploaded.exit_code == 0, uploaded.stderr
    assert uploaded.stdout.strip() == demo_id


def test_mistakes_are_one_clear_line(cli: Cli, tmp_path: Path) -> None:
    cli.key = account_key(cli, "cli-mistakes")
    _driver(cli, "bob")
    assert_one_line_error(cli("demos", "import", "missing.csv"), "no such file", "missing.csv")
    assert_one_line_error(cli("demos", "record", "bob", "--model", "Krauss2"), "model", "Krauss")
    assert_one_line_error(
        cli("demos", "record", "bob", "--param", "tau=abc"), "tau=abc", "not a number"
    )
    assert_one_line_error(cli("demos", "record", "bob", "--param", "tau"), "NAME=VALUE")
    assert_one_line_error(
        cli("demos", "download", "dem_0123456789abcdef", "--format", "npz"), "parquet", "csv"
    )
    watched = cli("jobs", "watch", "job_nope")
    assert_one_line_error(watched, "job")
    assert "%" not in watched.stderr  # no progress bar before the error
    assert_one_line_error(cli("jobs", "watch", "job_0123456789abcdef"), "404")
    assert_one_line_error(cli("drivers", "show", "nobody"), "no driver named 'nobody'")
    assert_one_line_error(cli("controllers", "show", "ctl_ffff"), "no controller id starts")
    multi = cli("demos", "upload", "bob", str(EXAMPLE_CSV))
    assert_one_line_error(multi, f"persona demos import {EXAMPLE_CSV}")
    assert_one_line_error(cli("train", "bob", "--demo", "dem_x", "--config", "{"), "--config")
    assert_one_line_error(
        cli("run", "ring_road", "--controller", "ctl_x", "--duration", "10"), "--vehicles"
    )


@pytest.mark.slow
def test_an_ambiguous_prefix_is_refused(cli: Cli) -> None:
    cli.key = account_key(cli, "cli-prefix")
    driver = _driver(cli, "carol")
    demos = []
    for seed in range(12):  # 12 ids: two share their first hex digit
        body = cli.home / f"d{seed}.csv"
        body.write_bytes(idm_follower_csv(5, seed=seed))
        demos.append(cli("demos", "upload", driver, str(body)).stdout.strip())
    first_digits = [d[4] for d in demos]
    digit = next(x for x in first_digits if first_digits.count(x) > 1)
    assert_one_line_error(cli("demos", "show", f"dem_{digit}"), "ambiguous")
    unique = next(d for d in demos if first_digits.count(d[4]) == 1)
    shown = cli("demos", "show", unique[4:9], "--json")  # without the kind's prefix too
    assert shown.exit_code == 0, shown.stderr
    assert json.loads(shown.stdout)["id"] == unique


def test_finding_the_service(cli: Cli, tmp_path: Path) -> None:
    # No key anywhere: the 401 says where keys were looked for.
    missing = cli("drivers", "list", key=None)
    config = cli.home / "config" / "persona" / "config.toml"
    assert_one_line_error(missing, "401", "PERSONA_API_KEY", str(config), "persona login")
    # A refused key says where it came from.
    assert_one_line_error(cli("drivers", "list", key="pk_wrong"), "PERSONA_API_KEY", "refused")
    # Nobody listening: say so and hint at `persona serve`.
    down = cli("drivers", "list", PERSONA_URL="http://127.0.0.1:9")
    assert_one_line_error(down, "not reachable at http://127.0.0.1:9", "persona serve")
    # `persona login` checks the key, stores it 0600; then no environment is needed.
    wrong = cli("login", cli.url, "--key", "pk_wrong", key=None)
    assert_one_line_error(wrong, "401")
    assert not config.exists()
    logged = cli("login", cli.url, "--key", cli.key or "", key=None, PERSONA_URL="")
    assert logged.exit_code == 0, logged.stderr
    assert stat.S_IMODE(os.stat(config).st_mode) == 0o600
    listed = cli("drivers", "list", key=None, PERSONA_URL="")
    assert listed.exit_code == 0, listed.stderr
    out = cli("logout")
    assert out.exit_code == 0 and not config.exists()


def test_debug_shows_the_traceback(cli: Cli) -> None:
    with pytest.raises(FileNotFoundError):
        cli("--debug", "demos", "import", "missing.csv")


def test_deleting_answers_json_and_forgets(cli: Cli) -> None:
    cli.key = account_key(cli, "cli-delete")
    driver = _driver(cli, "dora")
    body = cli.home / "d.csv"
    body.write_bytes(idm_follower_csv(5))
    demo = cli("demos", "upload", "dora", str(body)).stdout.strip()
    csv = cli("demos", "download", demo, "--format", "csv", "-o", str(cli.home), "--json")
    assert json.loads(csv.stdout)["path"] == str(cli.home / f"{demo}.csv")
    assert json.loads(cli("demos", "delete", demo[:10], "--json").stdout) == {"deleted": demo}
    assert json.loads(cli("drivers", "delete", "dora", "--json").stdout) == {"deleted": driver}
    assert_one_line_error(cli("drivers", "show", "dora"), "no driver named 'dora'")
