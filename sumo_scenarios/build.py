"""Regenerate every scenario's ``*.net.xml`` from its plain XML sources.

Run ``python -m sumo_scenarios.build`` (optionally with scenario names) after editing a
``*.nod.xml`` / ``*.edg.xml`` / ``*.con.xml`` / ``*.tll.xml``. The generated nets are committed so
a session never needs netconvert at run time; this script only exists so the nets can be
reproduced from the sources with the ``netconvert`` shipped in the ``eclipse-sumo`` wheel.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

# Options shared by all scenarios. Fixed options keep the generated files stable between runs
# (no timestamps/paths in the header) so regenerating only shows real changes in a diff.
COMMON_OPTIONS = [
    "--no-turnarounds",
    "true",
    "--offset.disable-normalization",
    "true",
    "--output.street-names",
    "false",
    "--no-warnings",
    "true",
    "--xml-validation",
    "never",
]

# Per-scenario extras: the urban arterial gets actuated-free fixed-time programs (deterministic).
EXTRA_OPTIONS: dict[str, list[str]] = {
    "urban_arterial": ["--tls.default-type", "static", "--tls.cycle.time", "60"],
}


def find_netconvert() -> str:
    """Locate netconvert: the eclipse-sumo wheel first, then SUMO_HOME, then PATH."""
    candidates: list[Path] = []
    try:
        import sumo  # the eclipse-sumo wheel exposes SUMO_HOME

        candidates.append(Path(sumo.SUMO_HOME) / "bin" / "netconvert")
    except ImportError:
        pass
    if os.environ.get("SUMO_HOME"):
        candidates.append(Path(os.environ["SUMO_HOME"]) / "bin" / "netconvert")
    exe_dir = Path(sys.executable).parent
    candidates.append(exe_dir / "netconvert")
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    found = shutil.which("netconvert")
    if found:
        return found
    raise SystemExit("netconvert not found: pip install eclipse-sumo (or set SUMO_HOME)")


def scenario_dirs() -> list[Path]:
    return sorted(p.parent for p in HERE.glob("*/scenario.toml"))


def build(name: str, netconvert: str | None = None) -> Path:
    """Build ``<name>/<name>.net.xml`` from the sources found in the scenario folder."""
    d = HERE / name
    netconvert = netconvert or find_netconvert()
    cmd = [netconvert]
    for suffix, opt in (
        ("nod", "--node-files"),
        ("edg", "--edge-files"),
        ("con", "--connection-files"),
        ("tll", "--tllogic-files"),
    ):
        src = d / f"{name}.{suffix}.xml"
        if src.exists():
            # Relative paths (cwd = scenario dir) keep this machine's paths out of the output.
            cmd += [opt, src.name]
    out = f"{name}.net.xml"
    cmd += ["--output-file", out, *COMMON_OPTIONS, *EXTRA_OPTIONS.get(name, [])]
    proc = subprocess.run(cmd, cwd=d, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"netconvert failed for {name}:\n{proc.stderr}")
    _strip_header(d / out)
    return d / out


def _strip_header(path: Path) -> None:
    """Drop netconvert's generated comment block (it embeds the date and version)."""
    text = path.read_text()
    start = text.find("<!-- generated on")
    if start != -1:
        end = text.find("-->", start)
        text = text[:start] + text[end + 3 :].lstrip("\n")
        path.write_text(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="scenarios to build (default: all)")
    args = parser.parse_args(argv)
    names = args.names or [d.name for d in scenario_dirs()]
    netconvert = find_netconvert()
    for name in names:
        out = build(name, netconvert)
        print(f"built {out.relative_to(HERE.parent)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
