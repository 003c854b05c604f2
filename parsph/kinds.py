"""Particle kinds (the ``kind`` field, int8)."""
FLUID = 0
WALL = 1
FIBRE_END = 2
AGGREGATE = 3
NAMES = {FLUID: "fluid", WALL: "wall", FIBRE_END: "fibre end", AGGREGATE: "aggregate"}
