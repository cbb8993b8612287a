"""rdsl: multimodal dialogue games as text, compiled for policy learning."""

__version__ = "0.1.0"

__all__ = ["Recognition", "Session", "SessionError"]


def __getattr__(name: str):
    """`rdsl.Session` and its companions, imported on first use: `import rdsl` stays cheap."""
    if name in __all__:
        from rdsl.runtime import session

        return getattr(session, name)
    raise AttributeError(f"module 'rdsl' has no attribute {name!r}")
