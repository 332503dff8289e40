"""Figures: plots of a Result or file (``plot``), the paper's figures
(``figures``) and the reproduction of the paper (``reproduce``). The top
library layer: imports every layer below it, nothing imports it but the
command line.
"""
