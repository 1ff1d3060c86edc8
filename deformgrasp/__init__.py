"""deformgrasp: a staged, resumable dataset pipeline for grasp transfer by shape deformation."""
__version__ = "0.1.0"


def open_dataset(path, table=None):
    """Each table of a deformgrasp output folder as a `pyarrow.dataset.Dataset` (see `deformgrasp.dataset`)."""
    from .dataset import open_dataset as _open

    return _open(path, table)
