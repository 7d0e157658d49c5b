"""Issue-8 layout: the bus, its messages and their transport security."""
