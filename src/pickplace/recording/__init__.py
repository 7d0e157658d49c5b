"""Recording a run to MCAP (ROS 2 profile) and reading a recording back."""
