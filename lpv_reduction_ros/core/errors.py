"""Typed exceptions of the numerical core.

Every exception raised on purpose by the core derives from :class:`LPVError` and from the built-in
exception that describes its nature, so callers may catch either (``except ValueError`` works for
bad input, ``except LPVError`` for everything the library raises deliberately).
"""

from __future__ import annotations


class LPVError(Exception):
    """Base class of every error raised on purpose by lpv_reduction_ros."""


class ModelValidationError(LPVError, ValueError):
    """A model's data is malformed: wrong shape, non-finite values, bad ranges, unknown names."""


class IllPosedError(ModelValidationError):
    """The LFT is not well posed: ``I - Dvw Delta`` is singular for some admissible Delta."""


class UnstableSystemError(LPVError, ValueError):
    """The system is not (robustly) stable, so no finite L2 bound exists."""


class InfeasibleError(LPVError, RuntimeError):
    """An LMI problem has no solution (the solver proved infeasibility)."""


class SolverError(LPVError, RuntimeError):
    """A numerical solver failed to return a usable (optimal) solution."""


class VerificationError(LPVError, RuntimeError):
    """A certificate returned by a solver does not pass the independent numpy check."""


class DocumentError(LPVError, ValueError):
    """A model document (file or message) is malformed, of an unknown version, or missing."""


class CacheMissError(LPVError, LookupError):
    """A stage's result is not in the cache, and the caller asked to read the cache only, not to compute."""


class ConfigError(LPVError, ValueError):
    """A configuration file or option is malformed."""


class BagError(LPVError, ValueError):
    """A rosbag2 bag is missing, corrupted, truncated, or lacks the topics or fields required."""


class MetricsError(LPVError, ValueError):
    """Run data cannot be scored: too short, non-finite, not a single step, or no common stamps."""


class UnstabilisableError(LPVError, ValueError):
    """A design problem has no stabilising controller: a mode that is not stable cannot be reached
    by the control input or seen by the measurement (not stabilisable / not detectable)."""


class ChannelNamesError(BagError):
    """Two recorded loops carry different signal names (or numbers of channels): they cannot be compared."""
