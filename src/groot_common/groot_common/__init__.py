"""groot_common: the ROS plumbing every groot-ros package shares — runtime set-up, the topic contract, message
conversion, stamp matching, bag I/O, the robot contract, the graph launcher and the test fixtures."""

__version__ = "0.1.0"
