"""Issue-8 layout: the applications built on the nodes and the task."""
