"""The model: pure, jit-able physics with no I/O and no printing.

Parameters and presets (``params``), the contact laws (``contact``), the
cell's walls and blades (``cell``), the neighbour list (``neighbors``),
the bounds of a healthy state (``health``), the state pytree (``state``),
the stages of one time step (``step``) and the trajectories made of them
(``advance``). Imports nothing above it.
"""
