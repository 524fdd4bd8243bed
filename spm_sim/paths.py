"""Where the project's data files are: the source tree's config/ or the installed share/."""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path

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
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory(PACKAGE)) / "config"
