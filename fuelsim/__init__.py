"""fuelsim: an open simulator and fault-diagnosis benchmark of an aircraft main fuel pump circuit."""

__version__ = "0.1.0"
