"""rdsl: multimodal dialogue games as text, compiled for policy learning."""

__version__ = "0.1.0"
