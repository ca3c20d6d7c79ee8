"""The margin critic's training objective, task-free: one loop for every task.

Each step draws a batch of same-context (positive, negative) pairs from ``pairs`` and takes the
regularised margin loss. With ``hard_negatives``, every ``hard_every`` steps the task's
``mine(model, idx, gen) -> (states (n, D), bad (n,))`` settles training contexts ``idx`` with the
evaluated Settling method on the current critic, and each settled state that the task calls bad
replaces a negative of its context: the operator's own failure modes become negatives. ``slot``
says which negative a mined state replaces: 'first' (slot 0, read back as the batch's hard
negative) or 'random' (a random slot, read back at the batch's own negative index).
The mined pool lives in ``hard``, which ``fit`` checkpoints, so a resumed run is bit-identical.
"""
from __future__ import annotations

from typing import Callable, Optional

import torch

from settling.learning.losses import regularised_margin_loss


def margin_critic_objective(model, pairs: dict, lc, batch_size: int,
                            mine: Optional[Callable] = None, slot: str = "first") -> tuple[Callable, dict]:
    """(loss(gen) -> (loss, logs), hard), the loss closure and its mined-negative state."""
    feats, pos, neg = pairs["features"].float(), pairs["positives"].float(), pairs["negatives"].float()
    C, P, D = pos.shape
    Q = neg.shape[1]
    if lc.hard_negatives and mine is None:
        raise ValueError("critic.hard_negatives needs the task's mining function (the Settling method to mine with)")
    if slot not in ("first", "random"):
        raise ValueError(f"slot must be 'first' or 'random', got {slot!r}")
    hard = {"states": None, "step": 0, "mined": 0}

    def mine_step(gen) -> int:
        idx = torch.randperm(C, generator=gen)[: lc.hard_contexts]
        model.eval()
        states, bad = mine(model, idx, gen)
        model.train()
        pool = hard["states"] if hard["states"] is not None else neg.clone()
        if slot == "first":
            pool[idx[bad], 0] = states[bad].float()
        else:
            s = torch.randint(0, Q, (len(idx),), generator=gen)
            pool[idx[bad], s[bad]] = states[bad].float()
        hard["states"] = pool
        hard["mined"] = int(bad.sum())
        return hard["mined"]

    def loss(gen):
        hard["step"] += 1
        B = batch_size
        c = torch.randint(0, C, (B,), generator=gen)
        sp = pos[c, torch.randint(0, P, (B,), generator=gen)]
        q = torch.randint(0, Q, (B,), generator=gen)
        sn = neg[c, q]
        logs = {}
        if lc.hard_negatives:
            if hard["step"] % lc.hard_every == 0:
                logs["mined_bad"] = mine_step(gen)
            if hard["states"] is not None:
                use = torch.rand(B, generator=gen) < lc.hard_fraction
                sn = torch.where(use[:, None], hard["states"][c, 0 if slot == "first" else q], sn)
        total, hinge, e_pos, e_neg = regularised_margin_loss(model, sp, sn, feats[c], lc)
        with torch.no_grad():
            logs.update({"margin_violation_rate": float((hinge > 0).float().mean()),
                         "energy_gap": float((e_neg - e_pos).mean()),
                         "energy_pos": float(e_pos.mean()), "energy_neg": float(e_neg.mean()),
                         "energies/positives": e_pos.detach(), "energies/negatives": e_neg.detach()})
        return total, logs

    return loss, hard
