"""Small helpers the tests share (imported as ``helpers``: pytest puts tests/ on the path)."""
import torch


def tensors_equal(a, b) -> bool:
    """Every tensor of two nested state containers is bit-identical (and the structure matches)."""
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(tensors_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(tensors_equal(x, y) for x, y in zip(a, b))
    return a == b
