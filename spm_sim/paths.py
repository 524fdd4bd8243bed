"""Where the project's data files are: the source tree's config/ or the installed share/;
and reading them (a data file's YAML document, parsed once per content)."""

from __future__ import annotations

import copy
import os
from functools import cache, lru_cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import yaml
from ament_index_python.packages import get_package_share_directory

PACKAGE = "spm_aec"
CONFIG_ENV = "SPM_AEC_CONFIG_DIR"  # override, e.g. for a user's own case library


@cache
def config_dir() -> Path:
    """config/ of the source tree when running from it, else share/spm_aec/config."""
    override = os.environ.get(CONFIG_ENV)
    if override:
        return Path(override)
    source = Path(__file__).resolve().parents[1] / "config"
    if source.is_dir():
        return source
    return Path(get_package_share_directory(PACKAGE)) / "config"


@cache
def docs_dir() -> Path:
    """docs/ of the source tree when running from it, else share/spm_aec/docs (the texts the
    reports include)."""
    source = Path(__file__).resolve().parents[1] / "docs"
    if source.is_dir():
        return source
    return Path(get_package_share_directory(PACKAGE)) / "docs"


def software_version() -> str:
    """The installed spm_aec version (package.xml's), "0+source" when not installed."""
    try:
        return version(PACKAGE)
    except PackageNotFoundError:
        return "0+source"


def read_yaml(path: str | Path) -> Any:
    """A YAML data file's document (a copy: the caller may change it), parsed once per
    content (path, modification time, size). Every Simulator reads its case's and its
    dynamics' files, and a contingency screen makes thousands of Simulators: the dynamics'
    parse alone was 15 % of a screening task. Raises OSError and yaml.YAMLError as reading
    and yaml.safe_load would."""
    path = Path(path).resolve()
    st = path.stat()
    return copy.deepcopy(_parsed_yaml(str(path), st.st_mtime_ns, st.st_size))


@lru_cache(maxsize=64)
def _parsed_yaml(path: str, _mtime_ns: int, _size: int) -> Any:
    return yaml.safe_load(Path(path).read_text())
