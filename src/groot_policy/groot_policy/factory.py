"""The one place that knows every policy family: the named configurations and the network each one builds.

``paper`` is the authors' GROOT configuration (for a GPU); ``cpu`` and ``cpu-ee`` narrow only the point encoder
(the cost that dominates a CPU step) and keep every interface, token count and the temporal model; ``rgbd-cpu`` is
the end-to-end RGB-D baseline on the same trunk.
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Dict, Mapping

from groot_policy.baseline import RgbdConfig, RgbdPolicyNet
from groot_policy.model import GrootConfig, GrootPolicyNet
from groot_policy.trunk import PolicyTrunk, TrunkConfig

FAMILIES = {GrootConfig.observation: (GrootConfig, GrootPolicyNet), RgbdConfig.observation: (RgbdConfig, RgbdPolicyNet)}

CONFIGS: Dict[str, TrunkConfig] = {
    "paper": GrootConfig(),
    # The CPU configurations give the joint token the end-effector position (with joints-only proprioception a
    # 100-epoch CPU run has to learn forward kinematics and ignores the object tokens), and their GMM components
    # keep a standard deviation of at least 0.05: the demonstrated gripper (exactly ±1) and rotation (≈ 0) let a
    # 1e-4 floor sharpen without bound, which dominates the NLL.
    "cpu": GrootConfig(name="cpu", encoder_widths=(32, 64, 128), ee_dim=3, gmm_min_std=0.05),
    # ``cpu`` whose group tokens also carry their centre relative to the end effector, so the offset the expert
    # acts on is an input instead of a difference the network has to form across attention.
    "cpu-ee": GrootConfig(name="cpu-ee", encoder_widths=(32, 64, 128), ee_dim=3, gmm_min_std=0.05,
                          ee_relative_centres=True),
    # The end-to-end baseline a user would otherwise pick: RGB-D images through a conv trunk with spatial
    # softmax (robomimic's visual encoder, from scratch), the same tokens, temporal transformer and GMM head.
    "rgbd-cpu": RgbdConfig(name="rgbd-cpu", ee_dim=3, gmm_min_std=0.05),
}


def config_named(name: str, **overrides) -> TrunkConfig:
    if name not in CONFIGS:
        raise ValueError(f"policy configuration {name!r}: expected one of {', '.join(CONFIGS)}")
    return replace(CONFIGS[name], **overrides)


def build_network(config: TrunkConfig) -> PolicyTrunk:
    """The network of a configuration's family."""
    if config.observation not in FAMILIES:
        raise ValueError(f"policy observation {config.observation!r}: expected one of {', '.join(FAMILIES)}")
    return FAMILIES[config.observation][1](config)


def config_from_dict(values: Mapping, source: str) -> TrunkConfig:
    """A configuration from its :meth:`~TrunkConfig.to_dict` form. Checkpoints written before the families had
    configurations of their own carry every family's fields: the other families' are ignored there."""
    family = values.get("observation", GrootConfig.observation)
    if family not in FAMILIES:
        raise ValueError(f"{source}: policy observation {family!r}: expected one of {', '.join(FAMILIES)}")
    cls = FAMILIES[family][0]
    own = {f.name for f in fields(cls)}
    known = own | {f.name for c, _ in FAMILIES.values() for f in fields(c)} | {"observation"}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"{source}: config fields {unknown} are unknown to this version of groot_policy")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if k in own})
