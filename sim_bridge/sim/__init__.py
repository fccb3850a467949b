"""ELMA's simulation: a fixed-step clock, the fieldbus, the functional blocks and controllers.

Nothing here reads the wall clock or a global random generator: a run is the
clock, one seeded ``random.Random`` and the nodes' models passed in, so the
same inputs give the same log byte for byte.
"""
