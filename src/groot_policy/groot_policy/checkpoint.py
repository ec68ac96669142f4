"""Policy checkpoints: the weights with the full model and normalization configuration, loaded safely.

A checkpoint is a plain dict saved with ``torch.save`` and read with ``weights_only=True`` (no pickled code
runs): ``format``, ``config`` (the family's configuration, :meth:`TrunkConfig.to_dict`), ``workspace``
(normalization bounds), ``state_dict`` and free-form ``metadata``. Loading into an expected configuration that differs is refused with the differing
fields named.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Dict, Optional, Tuple

import torch

from groot_perception.pointcloud import Workspace
from groot_policy.factory import build_network, config_from_dict
from groot_policy.trunk import PolicyTrunk, TrunkConfig

FORMAT = 2   # 2: point units of policy.normalize_groups v2 and proprioception statistics in the weights


def save_checkpoint(path: Path, net: PolicyTrunk, workspace: Workspace, metadata: Optional[Dict] = None) -> None:
    """Atomic: written to a temporary file beside ``path`` and renamed into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    config = {k: list(v) if isinstance(v, tuple) else v for k, v in net.config.to_dict().items()}
    document = {"format": FORMAT, "config": config,
                "workspace": {"min": [float(v) for v in workspace.minimum],
                              "max": [float(v) for v in workspace.maximum]},
                "state_dict": net.state_dict(), "metadata": dict(metadata or {})}
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(handle)
    try:
        torch.save(document, temporary)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def _config_from(document: Dict, path: Path) -> TrunkConfig:
    raw = document.get("config")
    if not isinstance(raw, dict):
        raise ValueError(f"checkpoint {path}: no config (expected the policy configuration's fields)")
    return config_from_dict(raw, f"checkpoint {path}")


def load_checkpoint(path: Path, expected: Optional[TrunkConfig] = None, map_location="cpu"
                    ) -> Tuple[PolicyTrunk, Workspace, Dict]:
    """(network in eval mode, workspace, metadata). ``expected``: refuse a checkpoint of another configuration."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path}: not found")
    try:
        document = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:
        raise ValueError(f"checkpoint {path}: unreadable ({type(error).__name__}: {error})") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        found = document.get("format") if isinstance(document, dict) else None
        raise ValueError(f"checkpoint {path}: not a groot_policy checkpoint of format {FORMAT} (found format "
                         f"{found}; retrain with this version)")
    config = _config_from(document, path)
    if expected is not None and expected != config:
        have, want = config.to_dict(), expected.to_dict()
        differing = {k: (have.get(k), want.get(k)) for k in sorted(set(have) | set(want)) if have.get(k) != want.get(k)}
        raise ValueError(f"checkpoint {path}: configuration differs from the expected one: " + ", ".join(
            f"{k} is {have!r}, expected {want!r}" for k, (have, want) in differing.items()))
    net = build_network(config)
    net.load_state_dict(document["state_dict"])
    bounds = document["workspace"]
    return net.eval(), Workspace(tuple(bounds["min"]), tuple(bounds["max"])), document.get("metadata", {})
