"""Learned point estimators and samplers as methods: the MSE proposal alone, an MDN (its best
component or a sample), a conditional DDPM and an IBC energy with sampling inference.

Each wraps a trained model whose ``sample``/``best`` returns (states (B, D), network evaluations
per context) and decodes the states on the task's ``space``. Stochastic ones draw everything from
the generator the harness hands them.
"""
from __future__ import annotations

from typing import Optional

import torch

from settling.methods.base import Method, MethodOutput, no_divergence


class _ModelMethod(Method):
    def __init__(self, space, model):
        self.space, self.model = space, model

    def output(self, states: torch.Tensor, net_evals: float, grad_evals: float = 0.0) -> MethodOutput:
        states = states.double()
        paths = self.space.decode(states)
        return MethodOutput(paths, no_divergence(paths), net_evals=net_evals, grad_evals=grad_evals,
                            info={"state": states})


class ProposalOnly(_ModelMethod):
    """A point-estimate proposal pi(c) on its own: one network evaluation."""

    def __call__(self, contexts, generator: Optional[torch.Generator] = None) -> MethodOutput:
        with torch.no_grad():
            return self.output(self.model(contexts).double(), 1)


class MDNBest(_ModelMethod):
    """The mean of the MDN's most probable component."""

    def __call__(self, contexts, generator=None) -> MethodOutput:
        with torch.no_grad():
            return self.output(*self.model.best(contexts))


class MDNSample(_ModelMethod):
    """One draw from the MDN's mixture."""

    stochastic = True

    def __call__(self, contexts, generator=None) -> MethodOutput:
        with torch.no_grad():
            return self.output(*self.model.sample(contexts, generator))


class DDPMSample(_ModelMethod):
    """Ancestral sampling of the conditional DDPM: one network evaluation per denoising step;
    ``steps`` respaces the model's diffusion steps to fewer (None: all of them)."""

    stochastic = True

    def __init__(self, space, model, *, steps: Optional[int] = None):
        super().__init__(space, model)
        self.steps = steps

    def variant(self, *, steps: Optional[int] = None) -> "DDPMSample":
        return DDPMSample(self.space, self.model, steps=steps)

    def __call__(self, contexts, generator=None) -> MethodOutput:
        with torch.no_grad():
            return self.output(*self.model.sample(contexts, generator, steps=self.steps))


class IBCSample(_ModelMethod):
    """Implicit BC: ``samples`` uniform draws refined by Langevin (``inference='langevin'``) or by
    derivative-free resampling (``'dfo'``), the lowest-energy one kept."""

    stochastic = True

    def __init__(self, space, model, *, inference: str = "langevin", samples: int = 32, steps: int = 30,
                 step_size: float = 0.01, noise: float = 0.1, dfo_iters: int = 3):
        super().__init__(space, model)
        if inference not in ("langevin", "dfo"):
            raise ValueError(f"ibc inference must be 'langevin' or 'dfo', got {inference!r}")
        self.kw = dict(method=inference, samples=samples, steps=steps, step_size=step_size, noise=noise,
                       dfo_iters=dfo_iters)

    def __call__(self, contexts, generator=None) -> MethodOutput:
        with torch.no_grad():
            states, n = self.model.sample(contexts, generator, **self.kw)
        return self.output(states, n, n if self.kw["method"] == "langevin" else 0)
