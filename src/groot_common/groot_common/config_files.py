"""Reading the project's YAML configuration files with errors that name the file."""

from __future__ import annotations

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
