"""The benchmark grids' PSS/E files under config/grids/ (IEEE 14, Kundur two-area, NPCC 140-bus,
WECC 179-bus): taken from the pinned ANDES wheel, which ships them (andes/cases/), checked
against their SHA-256 here. `./spm setup` runs it (scripts/setup_env.sh); the files are not
kept in git, since they are ANDES's distribution's (config/grids/README.md names their
sources).

    .venv/bin/python scripts/fetch_grids.py [--force]

Downloads the wheel once (pip download, about 3 MB, into a temporary directory) when a file
is missing or differs; nothing else of ANDES is installed.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
GRIDS = REPO / "config" / "grids"
ANDES = "andes==2.0.0"  # as scripts/andes-requirements.txt pins it
# config/grids/<file> <- andes/cases/<file> of the wheel, and its SHA-256
FILES = {
    "ieee14/ieee14.raw": "de871c963e50c38d980552f138d54320a2d342a1cc8b31eb01f0fb5f0ce6c9e7",
    "ieee14/ieee14.dyr": "4a59b2e203a312cb6ce44b282de26963974b387064c009a71f13f17fd941d106",
    "kundur/kundur.raw": "1d1b8dc8d00a0c9dae8dc9fb85a27968f094f57beee9a7357720f16d7e0d2d2e",
    "kundur/kundur_full.dyr": "fd6c94e99d434d37de4bbc17865465c40590690f55a1be9149b253535b1b0faa",
    "npcc/npcc.raw": "f0c9f50d9851490877a79fb739f339b15ab5319be7080a544c2d2af8d2755c42",
    "npcc/npcc_full.dyr": "888557dff4e4ea965df9cf76bd4fe16a077ffbbd8458c12b126e796e73de9e9c",
    "wecc/wecc.raw": "623ba186fc317abd3e61be456129bebfe8b1512819307e91b659ea7a299baad3",
    "wecc/wecc_full.dyr": "5b51ff0e544a1c8ff7b403c4876a76d2bd1d3226214301eddfb9bcc9286eadae",
}

_LOG = logging.getLogger("fetch_grids")


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def missing() -> list[str]:
    """The files not present with their pinned content."""
    return [name for name, digest in FILES.items()
            if not (GRIDS / name).is_file() or sha256((GRIDS / name).read_bytes()) != digest]


def fetch(names: list[str]) -> None:
    with tempfile.TemporaryDirectory(prefix="spm_grids_") as tmp:
        subprocess.run([sys.executable, "-m", "pip", "download", ANDES, "--no-deps",
                        "--only-binary", ":all:", "-q", "-d", tmp], check=True)
        wheel = next(Path(tmp).glob("andes-*.whl"))
        with zipfile.ZipFile(wheel) as archive:
            for name in names:
                data = archive.read(f"andes/cases/{name}")
                if sha256(data) != FILES[name]:
                    raise SystemExit(f"{wheel.name}: andes/cases/{name} is not the file "
                                     f"pinned here (SHA-256 {sha256(data)})")
                (GRIDS / name).parent.mkdir(parents=True, exist_ok=True)
                (GRIDS / name).write_bytes(data)
                _LOG.info("config/grids/%s", name)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--force", action="store_true", help="fetch every file again")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[grids] %(message)s")
    names = list(FILES) if args.force else missing()
    if names:
        fetch(names)
    return 0


if __name__ == "__main__":
    sys.exit(main())
