"""Issue-8 layout: the nodes on the bus (robot, motion server, client) and their guards."""
