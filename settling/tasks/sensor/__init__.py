"""Illustration III: conflicting-evidence sensor fusion: ``task`` (contexts, the evidence energy, closed forms) and ``plots``."""
