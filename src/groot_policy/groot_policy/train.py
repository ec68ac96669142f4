"""``groot_train``: behaviour cloning of the GROOT policy on a ``groot_bag2dataset`` HDF5 file.

    groot_train --config config/train_cpu.yaml --dataset data/stack.hdf5 --out runs/stack
    groot_train --config config/train_cpu.yaml --dataset ... --out runs/stack --set epochs=20 --set lr=3e-4
    groot_train ... --resume                      # continue from runs/stack/last.pt
    torchrun --standalone --nproc_per_node 2 -m groot_policy.train ...   # data-parallel (groot_policy.distributed)

AdamW (lr 1e-4, weight decay 1e-4), batch 16, 100 epochs, gradient clip 100, cosine annealing with warm
restarts stepped every batch, non-overlapping windows with a random offset each epoch (see windows.py). Keeps
``best.pt``, the checkpoint with the lowest epoch loss over all demos, and ``last.pt`` (with the optimizer,
scheduler and RNG state) to resume. Seeded; CUDA when present. Writes ``log.json`` and ``loss.png``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import h5py
import numpy as np
import torch
import yaml
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from groot_common.config_files import read_yaml
from groot_common.files import atomic_path
from groot_perception.pointcloud import Workspace
from groot_policy.checkpoint import save_checkpoint, weights_sha256
from groot_policy.distributed import (World, all_ranks, global_sum, start, stop, with_global_batch_norm,
                                      world_from_environment)
from groot_policy.factory import build_network, config_named
from groot_policy.processing import normalize_groups, workspace_centre
from groot_policy.windows import Window, epoch_windows, gather, valid_mask

LOG = logging.getLogger("groot.train")


@dataclass(frozen=True)
class TrainConfig:
    model: str = "cpu"              # a name in groot_policy.factory.CONFIGS
    epochs: int = 100
    batch_size: int = 16
    lr: float = 1e-4
    weight_decay: float = 1e-4
    grad_clip: float = 100.0
    restart_epochs: int = 25        # cosine warm-restart period (T_0), in epochs
    seed: int = 0
    save_every: int = 25            # also keep epoch_<n>.pt every this many epochs (0 = never): the ends of
                                    # cosine cycles, where the learning rate is lowest, are candidates to compare
    object_scale: tuple = ()        # (low, high): each object of a window scaled about its centroid by a factor
                                    # per axis drawn from U(low, high) (object-instance augmentation); () = off
    gripper_closure_scale: tuple = ()   # (low, high): in each window, how far the fingers are from fully open
                                    # (the set's widest opening) scaled by one factor from U(low, high), as if they
                                    # had closed on a wider object (high = 1: the demonstrated grasp); () = off
    latency_steps: dict = field(default_factory=dict)   # {steps: probability}: realtime latency augmentation
                                    # (latency_targets); {} = lockstep, a frame's action applied right after it
    model_overrides: dict = field(default_factory=dict)   # fields of the model configuration set on top of
                                    # `model`'s (e.g. {dropout: 0.0, mask_ratio: 0.0})
    mixed_precision: bool = True    # on a GPU: the forward pass in bfloat16 autocast (no loss scaling needed);
                                    # on the CPU always float32


def default_train_config_path() -> Path:
    """The project's ``config/train_cpu.yaml`` as shipped inside this package (groot_train's default)."""
    from importlib import resources
    return Path(str(resources.files("groot_policy").joinpath("data", "train_cpu.yaml")))


def load_train_config(path: Optional[Path], overrides: Sequence[str]) -> TrainConfig:
    values = read_yaml(path, "training config") if path else {}
    values = dict(values or {})
    known = {f.name: f.type for f in fields(TrainConfig)}
    for override in overrides:
        key, sep, value = override.partition("=")
        if not sep:
            raise ValueError(f"--set {override!r}: expected KEY=VALUE")
        values[key] = yaml.safe_load(value)
    unknown = set(values) - set(known)
    if unknown:
        raise ValueError(f"training config: unknown keys {sorted(unknown)}, expected some of {sorted(known)}")
    defaults = TrainConfig()
    config = replace(defaults, **{k: type(getattr(defaults, k))(v) for k, v in values.items()})
    if config.object_scale and not (len(config.object_scale) == 2 and 0 < config.object_scale[0] <= config.object_scale[1]):
        raise ValueError(f"training config object_scale {list(config.object_scale)}: expected [low, high] with "
                         f"0 < low <= high, or [] for none")
    model_fields = {f.name for f in fields(config_named(config.model))}
    unknown = sorted(set(config.model_overrides) - model_fields)
    if unknown:
        raise ValueError(f"training config model_overrides {unknown}: not fields of model {config.model!r} "
                         f"(expected some of {sorted(model_fields)})")
    closure = config.gripper_closure_scale
    if closure and not (len(closure) == 2 and 0 < closure[0] <= closure[1] <= 1):
        raise ValueError(f"training config gripper_closure_scale {list(closure)}: expected [low, high] with "
                         f"0 < low <= high <= 1, or [] for none")
    if config.latency_steps:
        latency = {int(k): float(v) for k, v in config.latency_steps.items()}
        if min(latency) < 1 or min(latency.values()) < 0 or abs(sum(latency.values()) - 1.0) > 1e-6:
            raise ValueError(f"training config latency_steps {config.latency_steps}: expected {{steps: probability}} "
                             f"with steps >= 1 and probabilities summing to 1 (e.g. {{2: 0.55, 3: 0.4, 4: 0.05}}), "
                             f"or {{}} for lockstep")
        config = replace(config, latency_steps=latency)
    return config


def draw_latency(latency_steps: Dict[int, float], shape: Tuple[int, ...], generator: torch.Generator) -> np.ndarray:
    """Per window step, a latency in steps drawn from ``{steps: probability}``."""
    steps = torch.tensor(list(latency_steps))
    weights = torch.tensor(list(latency_steps.values()), dtype=torch.float64)
    draws = torch.multinomial(weights, int(np.prod(shape)), replacement=True, generator=generator)
    return steps[draws].reshape(shape).numpy()


def scale_objects(batch: Dict[str, torch.Tensor], low: float, high: float, generator: torch.Generator) -> None:
    """Object-instance augmentation in place: every object of every window stretched per axis by a factor from
    U(low, high) about its centroid at each step — centres move away from it, neighbourhood offsets grow — as if
    the demonstration had handled a bigger, smaller or differently proportioned object. The action is kept: the
    demonstrations grasp and place by the object's centre, which stays."""
    centres, neighbourhoods = batch["centres"], batch["neighbourhoods"]          # (B, T, O, G, 3), (B, T, O, G, K, 3)
    b, _, o = centres.shape[:3]
    factors = low + (high - low) * torch.rand((b, 1, o, 1, 3), generator=generator).to(centres)
    pivot = centres.mean(dim=3, keepdim=True)
    batch["centres"] = pivot + factors * (centres - pivot)
    batch["neighbourhoods"] = neighbourhoods * factors.unsqueeze(-2)


def scale_gripper_closure(batch: Dict[str, torch.Tensor], open_width: float, low: float, high: float,
                          generator: torch.Generator) -> None:
    """Grasp-size augmentation in place: each window's finger opening becomes ``open − k·(open − opening)``
    with one ``k`` from U(low, high) for all its steps. Fully open stays fully open, and a grasp closed on the
    demonstrated object reads as one closed on an object wider across the fingers — an unseen instance stops the
    fingers wider apart, which a policy that saw only one object's closed opening takes for an open gripper."""
    gripper = batch["gripper"]                                                    # (B, T, 1) metres
    factors = low + (high - low) * torch.rand((gripper.shape[0], 1, 1), generator=generator).to(gripper)
    batch["gripper"] = open_width - factors * (open_width - gripper)


class DemoSet:
    """A dataset file in memory, normalized once with its workspace (the same normalization as the Policy)."""

    def __init__(self, path: Path, images: bool = False, ee_position: bool = False) -> None:
        """``images``: also load the RGB-D frames (the baseline's input; groot_bag2dataset --images)."""
        with h5py.File(path, "r") as f:
            data = f["data"]
            self.workspace = Workspace(tuple(float(v) for v in data.attrs["workspace_min"]),
                                       tuple(float(v) for v in data.attrs["workspace_max"]))
            self.demos = []
            for i in range(int(data.attrs["num_demos"])):
                d = data[f"demo_{i}"]
                centres, neighbourhoods = normalize_groups(d["obs/centres"][:], d["obs/neighbourhoods"][:],
                                                           self.workspace)
                demo = {"centres": centres, "neighbourhoods": neighbourhoods,
                        "joints": d["obs/joint_states"][:], "gripper": d["obs/gripper_states"][:],
                        "actions": d["actions"][:]}
                if ee_position:   # the arm input is [joints, end-effector position] (PolicyConfig.ee_dim)
                    demo["joints"] = np.concatenate([demo["joints"], d["obs/ee_pos"][:]], axis=1).astype(np.float32)
                if images:
                    if "rgb" not in d["obs"]:
                        raise ValueError(f"dataset {path}: no obs/rgb in demo_{i}; the RGB-D baseline needs a set "
                                         f"made with groot_bag2dataset --images SIZE")
                    depth = d["obs/depth"][:].astype(np.float32)
                    # (T, S, S, 1) as robomimic reads depth; sets made before that have (T, S, S)
                    demo["rgb"], demo["depth"] = d["obs/rgb"][:], depth[..., 0] if depth.ndim == 4 else depth
                for key, values in demo.items():
                    if key != "depth" and not np.all(np.isfinite(values)):   # (invalid depth is 0 to the network)
                        bad = int(np.count_nonzero(~np.isfinite(values)))
                        raise ValueError(f"dataset {path}: demo_{i} {key} has {bad} non-finite values; training on "
                                         "them gives NaN weights (convert the bags again with this version of "
                                         "groot_bag2dataset, which refuses them)")
                self.demos.append(demo)
        self.lengths = [len(d["actions"]) for d in self.demos]
        self.widest_opening = float(max(d["gripper"].max() for d in self.demos))   # fully open, m
        self.num_objects = self.demos[0]["centres"].shape[1]
        self.group_size = self.demos[0]["neighbourhoods"].shape[3]

    def batch(self, windows: List[Window], device, keys=("centres", "neighbourhoods", "joints", "gripper"),
              latency: Optional[np.ndarray] = None) -> Dict[str, torch.Tensor]:
        """``latency``: (windows, history) steps from each frame to its action (draw_latency): the latency
        augmentation of a realtime graph (latency_targets); None: lockstep."""
        if latency is None:
            out = {k: torch.from_numpy(np.stack([gather(self.demos[w.demo][k], w) for w in windows])).to(device)
                   for k in (*keys, "actions")}
        else:
            out = latency_targets(self.demos, windows, keys, latency, device)
        out["valid"] = torch.from_numpy(np.stack([valid_mask(w, self.lengths[w.demo]) for w in windows])).to(device)
        return out


def latency_targets(demos: List[Dict[str, np.ndarray]], windows: List[Window], keys: Sequence[str],
                    latency: np.ndarray, device) -> Dict[str, torch.Tensor]:
    """Training windows as a realtime graph presents them: the network acts on frame k about one step after it
    was taken, with the robot's state of then (policy_node's ``robot_state: newest``), and its command moves the
    arm ``latency`` steps after the frame. So a window step keeps its frame's object tokens, takes the next step's
    arm and gripper state, and as its target the action demonstrated ``latency`` steps later (the motion the
    demonstration made at the moment the command is applied). Steps past a demo's end repeat its last one."""
    state_keys = {"joints", "gripper"}
    out: Dict[str, List[np.ndarray]] = {k: [] for k in (*keys, "actions")}
    for window, lags in zip(windows, latency):
        demo = demos[window.demo]
        last = len(demo["actions"]) - 1
        frames = np.clip(window.steps(), 0, last)
        for key in keys:
            shift = np.minimum(lags, 1) if key in state_keys else 0
            out[key].append(demo[key][np.clip(frames + shift, 0, last)])
        out["actions"].append(demo["actions"][np.clip(frames + lags, 0, last)])
    return {k: torch.from_numpy(np.stack(v)).to(device) for k, v in out.items()}


class LossOf(torch.nn.Module):
    """The network's training loss as a module's forward, which DistributedDataParallel wraps."""

    def __init__(self, net) -> None:
        super().__init__()
        self.net = net

    def forward(self, batch: Dict[str, torch.Tensor]) -> torch.Tensor:
        return self.net.loss(batch)


def network_for(dataset_path: Path, model: str, overrides: Optional[Dict] = None):
    """The training set read for configuration ``model`` (with ``overrides`` of its fields) and a fresh network
    sized to it, with the set's proprioception statistics: (DemoSet, model config, network). ``groot_train`` and
    bench/train_bench.py."""
    overrides = dict(overrides or {})
    named = config_named(model, **overrides)
    images = named.observation == "rgbd"
    data = DemoSet(dataset_path, images=images, ee_position=named.ee_dim > 0)
    if images:
        model_config = config_named(model, **{**overrides, "image_size": int(data.demos[0]["rgb"].shape[1])})
    else:
        model_config = config_named(model, **{**overrides, "num_objects": data.num_objects,
                                              "group_size": data.group_size})
    net = build_network(model_config)
    net.set_proprio_statistics(np.concatenate([d["joints"] for d in data.demos]),
                               np.concatenate([d["gripper"] for d in data.demos]))
    if getattr(model_config, "ee_relative_centres", False):   # GROOT's cpu-ee
        net.set_centre_origin(workspace_centre(data.workspace))
    return data, model_config, net


def batch_bounds(count: int, batch_size: int) -> List[Tuple[int, int]]:
    """Global batches of an epoch's ``count`` windows: ``batch_size`` each, a last one under half of it joined
    to the one before (so no rank of a data-parallel run ever gets an empty share, whatever the world size)."""
    bounds = [(i, min(i + batch_size, count)) for i in range(0, count, batch_size)]
    if len(bounds) > 1 and bounds[-1][1] - bounds[-1][0] < batch_size // 2:
        bounds[-2:] = [(bounds[-2][0], count)]
    return bounds


def train(dataset_path: Path, out: Path, config: TrainConfig, resume: bool = False, world: World = World(),
          device: Optional[str] = None) -> Dict:
    """Train on ``dataset_path`` into ``out``; ``world``: this process's rank under torchrun (rank 0 alone
    writes), the same training as one process (:mod:`groot_policy.distributed`)."""
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    # Augmentation draws per rank (each rank augments its own share of a batch).
    augment = torch.Generator().manual_seed(config.seed + 1 + 1000 * world.rank)
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    data, model_config, net = network_for(dataset_path, config.model, config.model_overrides)
    if world.distributed and config.batch_size < 2 * world.size:
        raise ValueError(f"training config batch_size {config.batch_size}: the global batch, split over "
                         f"{world.size} ranks; expected at least {2 * world.size} (two windows per rank)")
    if config.object_scale and model_config.observation == "rgbd":
        raise ValueError(f"training config object_scale: scales object point groups; model {config.model!r} reads "
                         "images (set object_scale: [] for it)")
    if config.gripper_closure_scale and model_config.gripper_dim != 1:
        raise ValueError(f"training config gripper_closure_scale: scales the finger opening; model {config.model!r} "
                         f"has {model_config.gripper_dim} gripper inputs, expected 1")
    net = net.to(device)
    model = net
    if world.distributed:   # the statistics and gradients of the global batch (groot_policy.distributed)
        with_global_batch_norm(net)
        model = DistributedDataParallel(LossOf(net), device_ids=[world.local_rank] if device != "cpu" else None)
        torch.manual_seed(config.seed + world.rank)   # dropout and group masks: each rank its own draws
    optimizer = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    # T_0 in epochs, stepped with the fractional epoch: each cycle ends exactly at a multiple of restart_epochs
    # (where epoch_<n>.pt is saved), however many windows an epoch's random offsets cut.
    scheduler = torch.optim.lr_scheduler.CosineAnnealingWarmRestarts(optimizer, T_0=config.restart_epochs)
    out.mkdir(parents=True, exist_ok=True)
    mixed_precision = config.mixed_precision and str(device).startswith("cuda")
    log = {"config": config.__dict__, "model": model_config.to_dict(), "dataset": str(dataset_path), "epochs": [],
           "device": device, "world_size": world.size, "mixed_precision": mixed_precision}
    start_epoch, best = 0, float("inf")
    if resume and (out / "last.pt").is_file():
        state = torch.load(out / "last.pt", map_location=device, weights_only=True)
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        if state["scheduler"].get("T_0") != config.restart_epochs:
            raise ValueError(f"{out / 'last.pt'}: its learning-rate schedule (T_0={state['scheduler'].get('T_0')}) is "
                             f"not this run's (restart_epochs={config.restart_epochs} epochs; runs written before "
                             "the schedule counted epochs kept it in batches): train into a new --out")
        scheduler.load_state_dict(state["scheduler"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        if "augment_rng" in state:
            augment.set_state(state["augment_rng"])
        start_epoch, best, log = state["epoch"] + 1, state["best"], state["log"]
        log["world_size"] = world.size
        LOG.info("resumed at epoch %d (best loss %.4f)", start_epoch, best)
    for epoch in tqdm(range(start_epoch, config.epochs), desc="epochs", initial=start_epoch, total=config.epochs,
                      disable=not world.leader):
        net.train()
        windows = epoch_windows(data.lengths, model_config.history, rng)   # the same on every rank
        started, loss_sum, targets = time.monotonic(), 0.0, 0
        bounds = batch_bounds(len(windows), config.batch_size)
        if len(windows[bounds[0][0]:bounds[0][1]]) < world.size:
            raise ValueError(f"dataset {dataset_path}: {len(windows)} windows an epoch, fewer than the "
                             f"{world.size} ranks")
        for b, (i, j) in enumerate(bounds):
            share = world.share(windows[i:j])
            latency = (draw_latency(config.latency_steps, (len(share), model_config.history), augment)
                       if config.latency_steps else None)
            batch = data.batch(share, device, net.observation_keys, latency)
            if config.object_scale:
                scale_objects(batch, *config.object_scale, augment)
            if config.gripper_closure_scale:
                scale_gripper_closure(batch, data.widest_opening, *config.gripper_closure_scale, augment)
            with torch.autocast("cuda", dtype=torch.bfloat16) if mixed_precision else nullcontext():
                loss = (model(batch) if world.distributed else net.loss(batch)).float()
            share_targets = float(batch["valid"].sum())
            finite = bool(torch.isfinite(loss))
            if world.distributed:   # every rank stops together, or none does
                finite = global_sum(world, [0.0 if finite else 1.0])[0] == 0
            if not finite:
                raise ValueError(f"epoch {epoch}, batch {b}: the loss is {loss.item()}; training stopped before the "
                                 f"weights took it (lower the learning rate, or check the dataset); "
                                 + (f"{out / 'best.pt'} holds the best epoch so far ({best:.4f})"
                                    if np.isfinite(best) else "no checkpoint was written"))
            objective = loss
            if world.distributed:   # DDP averages over ranks: the global batch's mean, as in one process
                batch_targets = sum(float(valid_mask(w, data.lengths[w.demo]).sum()) for w in windows[i:j])
                objective = loss * (share_targets * world.size / max(batch_targets, 1.0))
            optimizer.zero_grad()
            objective.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), config.grad_clip)
            optimizer.step()
            scheduler.step(epoch + (b + 1) / len(bounds))
            loss_sum += loss.item() * share_targets
            targets += int(share_targets)
        loss_sum, targets = global_sum(world, [loss_sum, targets])
        epoch_loss = loss_sum / max(targets, 1)
        wall = time.monotonic() - started
        log["epochs"].append({"epoch": epoch, "loss": epoch_loss, "wall_s": wall, "targets_per_s": targets / wall,
                              "targets": int(targets), "lr": scheduler.get_last_lr()[0]})
        if world.distributed:   # what each rank holds after the epoch: one set of weights, or a bug
            log["rank_weights_sha256"] = all_ranks(world, weights_sha256(net.state_dict()))
        if not world.leader:
            continue
        if epoch_loss < best:
            best = epoch_loss
            save_checkpoint(out / "best.pt", net, data.workspace, {"epoch": epoch, "loss": epoch_loss,
                                                                  "dataset": str(dataset_path)})
        if config.save_every and (epoch + 1) % config.save_every == 0:
            save_checkpoint(out / f"epoch_{epoch + 1:03d}.pt", net, data.workspace,
                            {"epoch": epoch, "loss": epoch_loss, "dataset": str(dataset_path)})
        with atomic_path(out / "last.pt") as temporary:   # a crash mid-save must not lose the run
            torch.save({"model": net.state_dict(), "optimizer": optimizer.state_dict(),
                        "scheduler": scheduler.state_dict(), "rng": rng.bit_generator.state,
                        "torch_rng": torch.get_rng_state(), "augment_rng": augment.get_state(),
                        "epoch": epoch, "best": best, "log": log}, temporary)
        (out / "log.json").write_text(json.dumps(log, indent=2))
    if world.leader:
        plot_losses(log, out / "loss.png")
    return log


def plot_losses(log: Dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    epochs = [e["epoch"] for e in log["epochs"]]
    figure, axis = plt.subplots(figsize=(6, 3.5))
    axis.plot(epochs, [e["loss"] for e in log["epochs"]])
    axis.set_xlabel("epoch")
    axis.set_ylabel("GMM negative log-likelihood")
    axis.set_title(f"{log['model']['name']} on {Path(log['dataset']).name}")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(prog="groot_train", description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", type=Path, required=True, help="training set (HDF5 of groot_bag2dataset)")
    parser.add_argument("--out", type=Path, required=True, help="run folder: best.pt, last.pt, log.json, loss.png")
    parser.add_argument("--config", type=Path, default=default_train_config_path(),
                        help="training YAML (keys of TrainConfig; default: the shipped config/train_cpu.yaml; "
                             "config/train_paper.yaml is the authors' model)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")
    world = world_from_environment()
    if not world.leader:
        logging.getLogger().setLevel(logging.WARNING)   # one log per run: rank 0's
    try:
        config = load_train_config(args.config, args.set)
        LOG.info("training config %s%s: %s", args.config, f" with {' '.join(args.set)}" if args.set else "", config)
        if not args.dataset.is_file():
            raise ValueError(f"dataset {args.dataset}: not found")
        device = start(world)
        try:
            if world.distributed:
                LOG.info("data-parallel: %d ranks, %s", world.size, "nccl" if device != "cpu" else "gloo")
            log = train(args.dataset, args.out, config, resume=args.resume, world=world, device=device)
        finally:
            stop(world)
    except (ValueError, KeyError, OSError) as error:
        sys.exit(f"groot_train: {error}")
    if not world.leader:
        return
    last = log["epochs"][-1] if log["epochs"] else None
    if last:
        best = min(log["epochs"], key=lambda e: e["loss"])
        print(f"\n| epochs | first loss | last loss | best (epoch) | s/epoch | targets/s |\n|---|---|---|---|---|---|\n"
              f"| {len(log['epochs'])} | {log['epochs'][0]['loss']:.3f} | {last['loss']:.3f} | {best['loss']:.3f} "
              f"({best['epoch']}) | {np.median([e['wall_s'] for e in log['epochs']]):.1f} | "
              f"{np.median([e['targets_per_s'] for e in log['epochs']]):.0f} |")
    print(f"run folder: {args.out} (best.pt, last.pt, log.json, loss.png)")


if __name__ == "__main__":
    main()
