"""Calibration of model constants: targets of measured signals
(``targets``), the fit against them (``signals``), the oracle check of the
gradients against jaxgran's own windows (``oracle``), the history file
both write and ``CalibrationError`` (``history``), and the quick problems
of ``jaxgran calibrate --quick`` (``quick``). Imports the layers below it
(model, io, analysis, engine).
"""
