"""groot_perception: camera model, message conversion, runtime, perception cores and nodes of groot-ros."""

__version__ = "0.1.0"
