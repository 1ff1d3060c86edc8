"""deformgrasp: a staged, resumable dataset pipeline for grasp transfer by shape deformation."""
from .core.version import __version__

__all__ = ["__version__", "open_dataset"]


def open_dataset(path, table=None):
    """Each table of a deformgrasp output folder as a `pyarrow.dataset.Dataset` (see `deformgrasp.reader`)."""
    from .reader import (
        open_dataset as _open,  # here, not at the top: `import deformgrasp` stays light
    )

    return _open(path, table)
