"""Reading the project's YAML configuration files with errors that name the file."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import yaml


def read_yaml(path: Path, what: str):
    """Parsed YAML of ``path``; a missing or malformed file raises ``ValueError`` naming ``what`` and the path."""
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{what} {path}: not found") from None
    except yaml.YAMLError as error:
        raise ValueError(f"{what} {path}: invalid YAML ({error})") from None


#: The project's configuration folder inside a checkout; installed, it is share/groot_common/config.
CONFIG = "config"


def installed_config_dir() -> Path:
    """share/groot_common/config of this install, found through the ament index (a ROS 2 install) or beside
    this Python (a venv); a missing one is named."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            return Path(get_package_share_directory("groot_common")) / CONFIG
        except (PackageNotFoundError, OSError):   # not indexed, or no AMENT_PREFIX_PATH: a venv
            pass
    except ImportError:
        pass
    candidate = Path(sys.prefix) / "share" / "groot_common" / CONFIG
    if candidate.is_dir():
        return candidate
    raise ValueError(f"installed configuration: groot_common's share folder not found (no ament index entry, no "
                     f"{candidate}); install the workspace packages (scripts/setup.sh or colcon build)")


def find_config(path: os.PathLike) -> Path:
    """``path`` as given when it exists; else the installed file of that name: ``config/graphs/x.yaml`` (a path
    from the checkout's root), ``graphs/x.yaml`` or a graph's bare name ``x`` under share/groot_common/config."""
    given = Path(path)
    if given.exists():
        return given
    parts = given.parts[1:] if given.parts and given.parts[0] == CONFIG else given.parts
    installed = installed_config_dir()
    for candidate in (installed.joinpath(*parts), installed / "graphs" / f"{given.name}.yaml"):
        if parts and candidate.is_file():
            return candidate
    raise ValueError(f"{path}: no such file here, nor installed in {installed}")
