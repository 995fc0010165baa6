"""jaxtouch: reconstruct a deformable object's mesh from a few noisy touches, with
per-vertex uncertainty, and choose where to touch next. JAX end to end.

Example:
    >>> import jaxtouch
    >>> est = jaxtouch.load("cloth")
    >>> belief = est.reconstruct([0, 19, 210], [[0, 0, .1], [.7, 0, .1], [.4, .4, .2]])
    >>> belief.mean.shape, belief.variance.shape
    ((400, 3), (400,))
"""

__version__ = "0.1.0"

from jaxtouch.errors import JaxtouchError  # noqa: E402
from jaxtouch.objects import OBJECTS, get_object  # noqa: E402


def load(name_or_path):
    """Load a trained estimator: a shipped model by object name ('cloth', 'rope',
    'softbody', optionally 'cloth/deepsets') or a checkpoint directory by path."""
    from jaxtouch.estimator import load as _load

    return _load(name_or_path)


__all__ = ["load", "JaxtouchError", "OBJECTS", "get_object", "__version__"]
