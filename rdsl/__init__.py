"""rdsl: multimodal dialogue games as text, compiled for policy learning."""

from rdsl.errors import RdslUserError

__version__ = "0.1.0"

__all__ = ["RdslUserError", "Recognition", "Session", "SessionError"]
_SESSION = ("Recognition", "Session", "SessionError")  # from rdsl.runtime.session


def __getattr__(name: str):
    """`rdsl.Session` and its companions, imported on first use: `import rdsl` stays cheap."""
    if name in _SESSION:
        from rdsl.runtime import session

        return getattr(session, name)
    raise AttributeError(f"module 'rdsl' has no attribute {name!r}")
