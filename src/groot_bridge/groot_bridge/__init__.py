"""groot_bridge: simulation stand-in, teleop, recording, playback, graph launching and evaluation."""

__version__ = "0.1.0"
