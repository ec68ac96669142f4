"""The correspondence matchers by name: the one place that knows both, above the weight-free geometry matcher
(:mod:`groot_perception.correspondence`) and the DINOv2 one built on it (:mod:`groot_perception.dinov2`)."""

from __future__ import annotations

from groot_perception.correspondence import GeometryMatcher, Matcher
from groot_perception.dinov2 import Dinov2Matcher

MATCHERS = ("geometry", "dinov2")


def make_matcher(name: str, checkpoint: str = "") -> Matcher:
    """``geometry`` (weight-free) or ``dinov2`` (geometry + DINOv2 features from a local checkpoint)."""
    if name == "geometry":
        return GeometryMatcher()
    if name == "dinov2":
        if not checkpoint:
            raise ValueError("correspondence matcher 'dinov2': needs a local checkpoint path "
                             "(dinov2_vit*14_pretrain.pth)")
        return Dinov2Matcher(checkpoint)
    raise ValueError(f"correspondence matcher {name!r}: expected one of {', '.join(MATCHERS)}")
