"""fuelsim: an open simulator and fault-diagnosis benchmark of an aircraft main fuel pump circuit."""

__version__ = "0.2.0"


def __getattr__(name: str):
    # `fuelsim.load` without importing the model, solvers and h5py on `import fuelsim`.
    if name == "load":
        from fuelsim.io.reader import load

        return load
    raise AttributeError(f"module 'fuelsim' has no attribute {name!r}")
