"""iec-motion: create, edit and find character motions by rating them."""

__version__ = "0.1.0"
