"""Methods: ``method(contexts, generator) -> MethodOutput``. See ``settling.methods.base``."""
from settling.methods.base import Method, MethodOutput
from settling.methods.settling import OperatorConfig, Settling

__all__ = ["Method", "MethodOutput", "OperatorConfig", "Settling"]
