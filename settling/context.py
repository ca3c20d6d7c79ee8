"""The batch behaviour every context dataclass shares.

A context is a frozen dataclass of per-sample tensors (first dimension B, including ``seeds``)
plus plain constants, and an optional ``anchor`` (B, D) read by ``ProposalAnchor``. Subclassing
``BatchedContext`` gives it ``len``, slicing over the batch (``settle`` chunks large batches with
it), ``with_anchor``, and the ``dtype`` and ``device`` of its first floating-point field (what a
method casts its states to). Learned models read a context through ``features()`` (B, F).
"""
from __future__ import annotations

from dataclasses import fields, replace

import torch


class BatchedContext:
    def __len__(self) -> int:
        return self.seeds.shape[0]

    def __getitem__(self, idx):
        """The same contexts restricted to ``idx``: every tensor field is indexed, constants are kept."""
        return replace(self, **{f.name: getattr(self, f.name)[idx] for f in fields(self)
                                if isinstance(getattr(self, f.name), torch.Tensor)})

    def with_anchor(self, anchor: torch.Tensor):
        return replace(self, anchor=anchor)

    def _first_float(self) -> torch.Tensor:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, torch.Tensor) and v.is_floating_point():
                return v
        raise TypeError(f"{type(self).__name__} has no floating-point tensor field")

    @property
    def dtype(self) -> torch.dtype:
        return self._first_float().dtype

    @property
    def device(self) -> torch.device:
        return self._first_float().device

    def to(self, dtype=None, device=None):
        """The same contexts with every floating-point tensor in ``dtype`` and every tensor on ``device``."""
        def move(v):
            if not isinstance(v, torch.Tensor):
                return v
            return v.to(device=device, dtype=dtype if dtype is not None and v.is_floating_point() else None)
        return replace(self, **{f.name: move(getattr(self, f.name)) for f in fields(self)})

    def features(self) -> torch.Tensor:
        """(B, F) what a learned model reads of these contexts."""
        raise NotImplementedError(f"{type(self).__name__} has no features for a learned model")
