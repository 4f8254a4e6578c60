"""Exception types of fe2-dolfinx (standard library only).

Messages follow the pattern "expected X, got Y" and name the offending value.
"""


class FE2Error(Exception):
    """Base class of all fe2-dolfinx errors."""


class InputError(FE2Error, ValueError):
    """Bad user input: an option, a scene key, a value out of range."""


class NetworkFormatError(InputError):
    """A network file that cannot be read or is malformed."""


class SceneError(InputError):
    """A scene file with an unknown key or a bad value."""


class LoadStepError(FE2Error):
    """The load-step cut-back budget is spent; the last converged state was written."""


class RankError(FE2Error, RuntimeError):
    """Another MPI rank raised inside local work that is followed by a collective call.

    Raised on the ranks that did not raise themselves (the rank that did re-raises its own
    exception), so that no rank is left waiting in the collective; the message names the
    rank(s) and their exception.
    """
