"""TraceNet: the fully convolutional network, its backbones and its config."""
from .config import CLASSES, TraceNetConfig
from .tracenet import TraceNet, build_model

__all__ = ["CLASSES", "TraceNetConfig", "TraceNet", "build_model"]
