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
