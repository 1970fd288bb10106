"""Where the client finds the service and its key.

In order: ``PERSONA_URL`` / ``PERSONA_API_KEY`` (and ``PERSONA_ADMIN_KEY``) in the
environment; the user's config file (``persona login`` writes it:
``$XDG_CONFIG_HOME/persona/config.toml``, else ``~/.config/persona/config.toml``), whose key
is used only for the URL it was stored with; and last the ``admin.key`` that a local
``persona serve`` wrote into its data directory (``PERSONA_DATA_DIR``, else
``./persona-data``). Every place that was looked at is remembered, so that a 401 can say
where keys were looked for instead of a bare "missing API key".
"""

from __future__ import annotations

import json
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

DEFAULT_URL = "http://127.0.0.1:8000"


def config_path() -> Path:
    """The user's config file (it need not exist)."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base).expanduser() / "persona" / "config.toml"


def read_config(path: Path | None = None) -> dict[str, str]:
    """The stored ``url`` and ``api_key``; empty when there is no (readable) file."""
    path = path or config_path()
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return {}
    return {k: str(v) for k, v in data.items() if k in ("url", "api_key") and v}


def write_config(url: str, api_key: str, path: Path | None = None) -> Path:
    """Store URL and key, readable by the user alone (0600, created so: never world-readable
    even for an instant)."""
    path = path or config_path()
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    # JSON strings are valid TOML basic strings for these values (no control characters).
    text = f"url = {json.dumps(url)}\napi_key = {json.dumps(api_key)}\n"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(text)
    os.chmod(path, 0o600)  # an older file may have had wider permissions
    return path


def remove_config(path: Path | None = None) -> bool:
    path = path or config_path()
    try:
        path.unlink()
    except FileNotFoundError:
        return False
    return True


def _same_url(a: str, b: str) -> bool:
    return a.rstrip("/") == b.rstrip("/")


@dataclass
class Credentials:
    url: str
    api_key: str | None
    source: str | None  # where the key came from, e.g. "PERSONA_API_KEY"
    searched: list[str] = field(default_factory=list)  # every place looked at, in order

    def where(self) -> str:
        return ", ".join(self.searched)


def default_url() -> str:
    return os.environ.get("PERSONA_URL") or read_config().get("url") or DEFAULT_URL


def find_credentials(url: str | None = None, data_dir: str | Path | None = None) -> Credentials:
    """The service URL and the first key found for it (see the module's docstring)."""
    url = (url or default_url()).rstrip("/")
    searched = ["PERSONA_API_KEY", "PERSONA_ADMIN_KEY"]
    for variable in searched:
        if os.environ.get(variable):
            return Credentials(url, os.environ[variable], variable, searched)
    path = config_path()
    searched.append(str(path))
    stored = read_config(path)
    if stored.get("api_key") and _same_url(stored.get("url", DEFAULT_URL), url):
        return Credentials(url, stored["api_key"], str(path), searched)
    directory = Path(data_dir or os.environ.get("PERSONA_DATA_DIR", "persona-data")).expanduser()
    key_file = (directory / "admin.key").absolute()
    searched.append(str(key_file))
    if key_file.is_file():
        key = key_file.read_text().strip()
        if key:
            return Credentials(url, key, str(key_file), searched)
    return Credentials(url, None, None, searched)
