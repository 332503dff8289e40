"""Files: the HDF5 writer and reader, checkpoints and the output lock
(``hdf5``), the save policy and its frames (``save``), ``Result`` and
``load`` (``result``), host gathers (``host``), progress lines
(``progress``) and the VTK export (``export``). Imports only the model.
"""
