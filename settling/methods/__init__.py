"""Methods: ``method(contexts, generator) -> MethodOutput``. See ``settling.methods.base``."""
