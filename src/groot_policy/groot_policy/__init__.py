"""groot_policy: the GROOT policy model, dataset tools, training and the policy node."""

__version__ = "0.1.0"
