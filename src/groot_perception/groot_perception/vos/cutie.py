"""``cutie``: the learned VOS backend — Cutie (Cheng et al., CVPR 2024; XMem's successor) through its published
package ``rf-cutie``, from a local checkpoint only.

What real deployments on a GPU use (~0.3–0.5 s per 480×640 frame on a 2-core CPU, docs/perception.md). The
network is built from the package's own ``eval_config.yaml`` and
``model/{base,small}.yaml`` (composed here with OmegaConf; no Hydra app), its ResNet encoders built with
``pretrained=False`` (Cutie otherwise fetches ImageNet weights from the torch model zoo) and its weights loaded with
``torch.load(..., weights_only=True)`` from ``checkpoint`` — never ``get_default_model()``, which downloads and calls
``.cuda()``. Memory is Cutie's own bounded working memory (``max_mem_frames`` frames, long-term memory off).
Masks come back in the annotation's ids; the robot, when annotated, is tracked like any object.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from groot_common.camera import CameraIntrinsics
from groot_perception.vos.protocol import VosNotPrimedError, check_reset_inputs

MODELS = ("base", "small")
MAX_MEM_FRAMES = 5            # Cutie's default working memory (eval_config.yaml)


def cutie_config(model: str = "base", max_internal_size: int = -1):
    """Cutie's evaluation configuration for ``model``, composed from the package's YAML files."""
    from importlib import resources

    from omegaconf import OmegaConf
    if model not in MODELS:
        raise ValueError(f"cutie model {model!r}: expected one of {', '.join(MODELS)}")
    config_dir = resources.files("cutie") / "config"

    def load(name):
        document = OmegaConf.load(str(config_dir / name))
        for hydra_only in ("defaults", "hydra"):
            document.pop(hydra_only, None)
        return document

    model_cfg = load("model/base.yaml")
    if model == "small":
        model_cfg = OmegaConf.merge(model_cfg, load("model/small.yaml"))
    cfg = load("eval_config.yaml")
    cfg.model = model_cfg
    cfg.max_internal_size = int(max_internal_size)
    cfg.max_mem_frames = MAX_MEM_FRAMES
    # The per-dataset values Cutie's eval script copies up (mem_every, long-term memory) from its default, DAVIS.
    from cutie.inference.utils.args_utils import get_dataset_cfg
    get_dataset_cfg(cfg)
    cfg.use_long_term = False
    return cfg


def build_cutie(cfg):
    """``CUTIE(cfg)`` with its ResNet encoders randomly initialised instead of downloaded."""
    import cutie.model.utils.resnet as resnet
    from cutie.model.cutie import CUTIE
    originals = resnet.resnet18, resnet.resnet50
    resnet.resnet18 = lambda pretrained=True, **kwargs: originals[0](pretrained=False, **kwargs)
    resnet.resnet50 = lambda pretrained=True, **kwargs: originals[1](pretrained=False, **kwargs)
    try:
        return CUTIE(cfg).eval()
    finally:
        resnet.resnet18, resnet.resnet50 = originals


class CutieVos:
    name = "cutie"

    def __init__(self, checkpoint: Path, *, model: str = "base", max_internal_size: int = -1,
                 device: Optional[str] = None) -> None:
        import torch
        try:
            import cutie  # noqa: F401
        except ImportError:
            raise ValueError("cutie VOS backend: the rf-cutie package is not installed (pip install rf-cutie)") from None
        path = Path(checkpoint)
        if not path.is_file():
            raise ValueError(f"cutie VOS backend: checkpoint {path} not found (a local cutie-base-mega.pth or "
                             f"cutie-small-mega.pth; nothing is downloaded)")
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.cfg = cutie_config(model, max_internal_size)
        self.network = build_cutie(self.cfg)
        try:
            weights = torch.load(path, map_location="cpu", weights_only=True)
            self.network.load_weights(weights)
        except Exception as error:
            raise ValueError(f"cutie VOS backend: checkpoint {path} does not load into Cutie-{model} "
                             f"({type(error).__name__}: {str(error)[:300]})") from None
        self.network.to(self.device)
        self.checkpoint, self.model = path, model
        self.core = None
        self.ids = []

    def _image(self, frame: np.ndarray):
        import torch
        return torch.from_numpy(np.ascontiguousarray(frame)).to(self.device).permute(2, 0, 1).float() / 255.0

    def reset(self, frame: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, *,
              intrinsics: Optional[CameraIntrinsics] = None) -> None:
        import torch
        from cutie.inference.inference_core import InferenceCore
        self.ids = list(check_reset_inputs(frame, depth_m, mask))
        self.shape = mask.shape
        self.core = InferenceCore(self.network, cfg=self.cfg)   # fresh memory per episode
        with torch.inference_mode():
            self.core.step(self._image(frame), torch.from_numpy(mask.astype(np.int64)).to(self.device),
                           objects=self.ids)

    def step(self, frame: np.ndarray, depth_m: np.ndarray, *, stamp_ns: Optional[int] = None) -> np.ndarray:
        import torch
        if self.core is None:
            raise VosNotPrimedError("cutie VOS: reset() with the annotation frame and mask first")
        if frame.shape[:2] != self.shape:
            raise ValueError(f"cutie VOS: frame {frame.shape[:2]}: expected {self.shape} as at reset")
        with torch.inference_mode():
            probabilities = self.core.step(self._image(frame))
            mask = self.core.output_prob_to_mask(probabilities)
        return mask.to("cpu").numpy().astype(np.uint8)


def save_random_checkpoint(path: Path, model: str = "small", seed: int = 0) -> Path:
    """A randomly initialised Cutie in the upstream checkpoint format (a plain state dict), for plumbing tests."""
    import torch
    torch.manual_seed(seed)
    torch.save(build_cutie(cutie_config(model)).state_dict(), path)
    return Path(path)
