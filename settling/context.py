"""The batch behaviour every context dataclass shares.

A context is a frozen dataclass of per-sample tensors (first dimension B, including ``seeds``)
plus plain constants, and an optional ``anchor`` (B, D) read by ``ProposalAnchor``. Subclassing
``BatchedContext`` gives it ``len``, slicing over the batch (``settle`` chunks large batches with
it) and ``with_anchor``.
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
