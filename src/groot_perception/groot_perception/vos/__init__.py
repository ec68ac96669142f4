"""Video object segmentation backends behind one streaming protocol (docs/perception.md)."""

from groot_perception.vos.protocol import VosBackend, VosNotPrimedError, check_reset_inputs

__all__ = ["VosBackend", "VosNotPrimedError", "check_reset_inputs"]
