"""Pipeline exceptions and the CLI exit code each one maps to.

Every message names the file, key or prim at fault and what to do about it, so that one farm log line
is enough to fix the scene.
"""


def a_role(role: str) -> str:
    """"an emitter" / "a collider" for messages."""
    return ("an " if role[:1] in "aeiou" else "a ") + role


class PipelineError(Exception):
    """Base class; ``exit_code`` is what ``marangoni`` returns when it stops on this error."""

    exit_code = 1


class SceneError(PipelineError, ValueError):
    """Bad scene description: unknown key, wrong type, invalid frame range, missing file (exit 2)."""

    exit_code = 2


class AssetError(PipelineError, ValueError):
    """Bad asset: unknown prim path, non-watertight or degenerate emitter, empty scene (exit 2)."""

    exit_code = 2


class SimulationError(PipelineError, RuntimeError):
    """The solver could not advance a frame (exit 3)."""

    exit_code = 3


class CacheError(PipelineError, RuntimeError):
    """A cache file failed its checksum or is unreadable; it is never loaded (exit 4)."""

    exit_code = 4


class CacheLocked(PipelineError, RuntimeError):
    """Another bake holds the cache folder (exit 5)."""

    exit_code = 5


class InternalError(PipelineError, RuntimeError):
    """An unexpected exception (a bug) in a bake stage (exit 1).

    Raised ``from`` the original exception with the ``stage`` and ``frame`` (None outside the
    per-frame stages) where it happened; :func:`pipeline.stages.bake` writes the full traceback to
    ``CACHE/logs/`` and sets ``log_path``, so the terminal gets one line naming the frame, the stage
    and the log file.
    """

    exit_code = 1

    def __init__(self, stage: str, frame: int | None = None, log_path: str | None = None):
        self.stage, self.frame, self.log_path = stage, frame, log_path
        super().__init__(stage, frame)

    def __str__(self) -> str:
        cause = self.__cause__
        what = f"{type(cause).__name__}: {cause}" if cause is not None else "unknown error"
        where = (self.stage if " " in self.stage else f"stage {self.stage}") + (
            f", frame {self.frame}" if self.frame is not None else "")
        log = f"the full traceback is in {self.log_path}" if self.log_path else "rerun with -v for the traceback"
        return (f"internal error in {where}: {what}. This is a bug in Marangoni, not in the scene; {log} "
                "(please attach it to a report). Completed frames are kept: the next bake resumes after them.")


class Terminated(Exception):
    """Raised from the SIGTERM handler so that the bake unwinds through its ``finally`` blocks."""


def caused_by_terminated(exc: BaseException) -> bool:
    """True when ``exc`` is or wraps a :class:`Terminated` (a SIGTERM that arrived while Numba was
    loading a cached kernel surfaces as a ``SystemError`` whose cause is the handler's exception)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, Terminated):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def is_bug(exc: BaseException) -> bool:
    """True for an exception that is neither a pipeline error (with its own message and exit code)
    nor a termination: what :class:`InternalError` wraps."""
    return isinstance(exc, Exception) and not isinstance(exc, PipelineError) and not caused_by_terminated(exc)
