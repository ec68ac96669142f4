"""Ship a trained run as a small, documented checkpoint: ``checkpoints/<task>/policy.pt``, the annotation
the VOS primes on (``annotation/``) and ``provenance.json``.

    python -m groot_policy.provenance --run work/reproduce/stack/run --dataset .../dataset.hdf5 \\
        --annotation .../annotation --out checkpoints/stack --command "make reproduce TASK=stack"

The provenance records how the checkpoint was made (command, seeds, SHA-256 of the dataset and of the
checkpoint, the annotation's object names, the training curve's summary, versions, compute), so a user can
tell what they are running and make it again.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import time
from pathlib import Path
from typing import Dict, Optional, Sequence

from groot_common.config_files import read_yaml
from groot_policy.checkpoint import file_sha256 as sha256, load_checkpoint, weights_sha256


def ship(run: Path, dataset: Path, annotation: Path, out: Path, command: str, seconds: Optional[float] = None,
         checkpoint_name: str = "best.pt") -> Dict:
    import torch
    source = run / checkpoint_name
    net, _, metadata = load_checkpoint(source)          # refuses anything that is not a valid checkpoint
    log = json.loads((run / "log.json").read_text())
    epochs = log["epochs"]
    out.mkdir(parents=True, exist_ok=True)
    # Weights stored as float16 (half the size in the repository); loading casts them back to float32, and the
    # closed-loop numbers are measured with this file.
    document = torch.load(source, map_location="cpu", weights_only=True)
    document["state_dict"] = {k: v.half() if v.is_floating_point() else v for k, v in document["state_dict"].items()}
    document["metadata"] = {**document.get("metadata", {}), "stored_as": "float16"}
    document["weights_sha256"] = weights_sha256(document["state_dict"])
    (out / "provenance.json").unlink(missing_ok=True)   # the previous shipping's record is replaced below
    torch.save(document, out / "policy.pt")
    load_checkpoint(out / "policy.pt")
    if (out / "annotation").exists():
        shutil.rmtree(out / "annotation")
    shutil.copytree(annotation, out / "annotation")     # the VOS primes on it in the closed loop
    if (run / "loss.png").is_file():
        shutil.copyfile(run / "loss.png", out / "loss.png")
    info = read_yaml(annotation / "annotation.yaml", "annotation")
    provenance = {
        "command": command,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "checkpoint": {"file": "policy.pt", "sha256": sha256(out / "policy.pt"), "from": checkpoint_name,
                       "epoch": metadata.get("epoch"), "loss": metadata.get("loss"),
                       "model": net.config.name, "parameters": sum(p.numel() for p in net.parameters())},
        "dataset": {"file": str(dataset), "sha256": sha256(dataset)},
        "annotation": {"folder": "annotation", "objects": info.get("objects"), "source_bag": info.get("source_bag"),
                       "mask_sha256": info.get("mask_sha256")},
        "training": {"config": log["config"], "epochs": len(epochs), "first_loss": epochs[0]["loss"],
                     "last_loss": epochs[-1]["loss"], "best_loss": min(e["loss"] for e in epochs),
                     "train_wall_s": sum(e["wall_s"] for e in epochs), "device": log.get("device")},
        "pipeline_wall_s": seconds,
        "environment": {"python": platform.python_version(), "torch": torch.__version__, "cpus": os.cpu_count(),
                        "machine": platform.machine()},
    }
    (out / "provenance.json").write_text(json.dumps(provenance, indent=2) + "\n")
    return provenance


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="groot_train run folder")
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--annotation", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--command", required=True, help="the command that made the run")
    parser.add_argument("--checkpoint", default="best.pt", help="which checkpoint of the run to ship")
    parser.add_argument("--seconds", type=float, help="wall time of the whole pipeline")
    args = parser.parse_args(argv)
    try:
        provenance = ship(args.run, args.dataset, args.annotation, args.out, args.command, args.seconds,
                          args.checkpoint)
    except (ValueError, OSError, KeyError) as error:
        raise SystemExit(f"provenance: {error}")
    print(json.dumps(provenance["checkpoint"], indent=2))


if __name__ == "__main__":
    main()
