"""The model: pure, jit-able physics with no I/O and no printing.

Parameters and presets (``params``), the contact laws (``contact``), the
cell's walls and blades (``cell``), the neighbour list (``neighbors``),
the bounds of a healthy state (``health``), and the time step and its
trajectories (``step``). Imports nothing above it.
"""
