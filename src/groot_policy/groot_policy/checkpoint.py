"""Policy checkpoints: the weights with the full model and normalization configuration, loaded safely.

A checkpoint is a plain dict saved with ``torch.save`` and read with ``weights_only=True`` (no pickled code
runs): ``format``, ``config`` (the family's configuration, :meth:`TrunkConfig.to_dict`), ``workspace``
(normalization bounds), ``state_dict``, ``weights_sha256`` (a digest of every tensor, checked at load: a file
whose bytes changed after training is refused, not run) and free-form ``metadata``. A checkpoint shipped with a
``provenance.json`` beside it is also checked against the file hash recorded there. Loading into an expected
configuration that differs is refused with the differing fields named.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Dict, Optional, Tuple

import torch

from groot_common.files import atomic_path
from groot_perception.pointcloud import Workspace
from groot_policy.factory import build_network, config_from_dict
from groot_policy.trunk import PolicyTrunk, TrunkConfig

FORMAT = 2   # 2: point units of policy.normalize_groups v2 and proprioception statistics in the weights


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for chunk in iter(lambda: stream.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def weights_sha256(state_dict: Dict[str, torch.Tensor]) -> str:
    """A digest of every tensor (name, dtype, shape, bytes), independent of how the file was serialized."""
    digest = hashlib.sha256()
    for name in sorted(state_dict):
        tensor = state_dict[name].detach().cpu().contiguous()
        digest.update(f"{name}:{tensor.dtype}:{tuple(tensor.shape)};".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


def check_integrity(path: Path, document: Dict) -> None:
    """Refuses a checkpoint whose weights or file changed since they were recorded (bit flips, a truncated copy,
    a file replaced by hand): the weights digest stored at training, and a provenance.json file hash beside it."""
    recorded = document.get("weights_sha256")
    if recorded is not None and recorded != weights_sha256(document["state_dict"]):
        raise ValueError(f"checkpoint {path}: its weights do not match the digest recorded when it was saved "
                         "(the file is corrupt); restore it from where it was trained")
    provenance = path.parent / "provenance.json"
    if provenance.is_file():
        try:
            entry = json.loads(provenance.read_text()).get("checkpoint", {})
        except (OSError, ValueError, AttributeError) as error:
            raise ValueError(f"checkpoint {path}: {provenance} unreadable ({error})") from None
        if entry.get("file") == path.name and entry.get("sha256") and entry["sha256"] != file_sha256(path):
            raise ValueError(f"checkpoint {path}: its SHA-256 differs from the one recorded in {provenance} "
                             "(the file is corrupt or was replaced); restore it, or ship it again")


def save_checkpoint(path: Path, net: PolicyTrunk, workspace: Workspace, metadata: Optional[Dict] = None) -> None:
    """Atomic: written to a temporary file beside ``path`` and renamed into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    config = {k: list(v) if isinstance(v, tuple) else v for k, v in net.config.to_dict().items()}
    document = {"format": FORMAT, "config": config,
                "workspace": {"min": [float(v) for v in workspace.minimum],
                              "max": [float(v) for v in workspace.maximum]},
                "state_dict": net.state_dict(), "weights_sha256": weights_sha256(net.state_dict()),
                "metadata": dict(metadata or {})}
    with atomic_path(path) as temporary:
        torch.save(document, temporary)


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
    check_integrity(path, document)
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
