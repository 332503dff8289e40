"""Calibration of model constants: targets of measured signals
(``targets``), the fit against them (``signals``), the oracle check of the
gradients against jaxgran's own windows (``oracle``), the history file
both write and ``CalibrationError`` (``history``), the quick problems of
``jaxgran calibrate --quick`` (``quick``), and the protocol fit: targets
(``protocol_targets``), statistics (``protocol_stats``), the iteration
(``least_squares``), the fit (``protocol_fit``), its bootstrap interval
(``protocol_bootstrap``) and the emulator posterior (``emulator``).
Imports the layers below it (model, io, analysis, engine).
"""
