"""The package's version, in a module of its own so that jaxgran's modules
(io.py writes it into every file) need not import the package itself."""

__version__ = "0.2.0"
