"""User-facing errors.

Every error a user can cause (a malformed file, NaN positions, an out-of-range vertex,
an unknown object, a corrupt checkpoint) is raised as a subclass of `JaxtouchError` with a
one-line message. The CLI prints `jaxtouch: error: <message>` and exits with status 2;
library callers can catch `JaxtouchError`.
"""


class JaxtouchError(Exception):
    """Base class of all user-facing errors; the message is one line."""


class DatasetError(JaxtouchError):
    """A dataset file is missing, malformed or of the wrong schema."""


class CheckpointError(JaxtouchError):
    """A checkpoint is missing, corrupt, or does not match what it is used for."""


class TouchesError(JaxtouchError):
    """Touches are malformed: bad file, NaN/inf positions, out-of-range vertex, wrong grid dim."""


class UnknownNameError(JaxtouchError):
    """An unknown object, model, policy, preset or architecture name."""
