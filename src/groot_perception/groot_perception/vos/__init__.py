"""Video object segmentation backends behind one streaming protocol (DESIGN §6)."""

from groot_perception.vos.protocol import VosBackend, VosNotPrimedError, check_reset_inputs

__all__ = ["VosBackend", "VosNotPrimedError", "check_reset_inputs"]
