"""Analysis of recorded signals and frames: spectra and profiles
(``spectra``), peaks (``peaks``), signal statistics (``sigstats``),
steadiness (``steady``), slip events (``slips``), the rate laws
(``rate_law``) and the analysis of a file (``report``). Pure functions of
arrays, some jit-able inside the engine's graphs; imports the model and
io only.
"""
