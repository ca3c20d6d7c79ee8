"""The planar arm: three links, a joint-space path among K discs (``task.ArmTask``)."""
