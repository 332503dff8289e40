"""Calibration of model constants: targets of measured signals
(``targets``), the fit against them (``signals``), and the oracle check of
the gradients against jaxgran's own windows (``oracle``). Imports the
layers below it (model, io, analysis, engine).
"""
