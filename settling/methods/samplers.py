"""Learned point estimators and samplers as methods: the MSE proposal alone, an MDN's best component,
one draw of any sampler (an MDN, a DDPM, a flow-matching policy), and IBC with sampling inference.

Each wraps a trained model whose ``sample``/``best`` returns (states (B, D), network evaluations per
context) and decodes the states on the task's ``space``. Stochastic ones draw everything from the
generator the harness hands them. ``Sample`` passes its keywords to ``model.sample`` (``steps``: the
denoising or integration steps), so a new sampler needs no method class of its own.
"""
from __future__ import annotations

from typing import Optional

import torch

from settling.errors import ConfigError
from settling.methods.base import Method, MethodOutput, nonfinite_rows


class ModelMethod(Method):
    def __init__(self, space, model):
        self.space, self.model = space, model

    def output(self, states: torch.Tensor, net_evals: float, grad_evals: float = 0.0) -> MethodOutput:
        states = states.double()
        paths = self.space.decode(states)
        return MethodOutput(paths, nonfinite_rows(paths), net_evals=net_evals, grad_evals=grad_evals,
                            info={"state": states})


class ProposalOnly(ModelMethod):
    """A point-estimate proposal pi(c) on its own: one network evaluation."""

    def __call__(self, contexts, generator: Optional[torch.Generator] = None) -> MethodOutput:
        with torch.no_grad():
            return self.output(self.model(contexts).double(), 1)


class MDNBest(ModelMethod):
    """The mean of the MDN's most probable component."""

    def __call__(self, contexts, generator=None) -> MethodOutput:
        with torch.no_grad():
            return self.output(*self.model.best(contexts))


class Sample(ModelMethod):
    """One draw of ``model.sample(contexts, generator, **sample_kw)``: an MDN, a DDPM (``steps``: denoising
    steps, respaced from the model's diffusion steps; null: all), a flow-matching policy (``steps``:
    Euler steps)."""

    stochastic = True

    def __init__(self, space, model, **sample_kw):
        super().__init__(space, model)
        if not hasattr(model, "sample"):
            raise ConfigError(f"a Sample method needs a sampler model (an MDN, a DDPM, a flow), got {type(model).__name__}")
        self.sample_kw = {k: v for k, v in sample_kw.items() if v is not None}

    def variant(self, **knobs) -> "Sample":
        return Sample(self.space, self.model, **{**self.sample_kw, **knobs})

    def compute_curve(self, sweep) -> list:
        """Over its sampling steps (a DDPM: up to its diffusion steps), where the model has steps at all."""
        if "steps" not in self.sample_kw:
            return []
        most = getattr(self.model, "max_steps", None)
        return [({"steps": n}, self.variant(steps=n)) for n in sweep.sample_steps if most is None or n <= most]

    def __call__(self, contexts, generator=None) -> MethodOutput:
        with torch.no_grad():
            return self.output(*self.model.sample(contexts, generator, **self.sample_kw))


class GuidedSample(Sample):
    """A DDPM draw guided by a learned energy in its last denoising steps (Motion Planning Diffusion's cost
    guidance, Carvalho et al.): each of the last ``guide_last`` posterior means moves by
    -guide_scale * beta_t * grad_z E(state(z), c), E the ``constraint`` (the learned critic)."""

    def __init__(self, space, model, constraint, *, guide_scale: float = 1.0, guide_last: int = 5, **sample_kw):
        super().__init__(space, model, **sample_kw)
        if not hasattr(model, "timesteps"):
            raise ConfigError(f"a GuidedSample method needs a DDPM, got {type(model).__name__}")
        if not guide_scale >= 0 or not (isinstance(guide_last, int) and guide_last >= 0):
            raise ConfigError(f"guide_scale must be >= 0 and guide_last an integer >= 0, got {guide_scale!r}, {guide_last!r}")
        self.constraint, self.guide_scale, self.guide_last = constraint, float(guide_scale), guide_last

    def variant(self, **knobs) -> "GuidedSample":
        return GuidedSample(self.space, self.model, self.constraint, guide_scale=self.guide_scale,
                            guide_last=self.guide_last, **{**self.sample_kw, **knobs})

    def __call__(self, contexts, generator=None) -> MethodOutput:
        calls = {"n": 0}

        def guide(z):
            with torch.enable_grad():
                z = z.detach().requires_grad_(True)
                e = self.constraint(self.model.full_state(z), contexts).sum()
                calls["n"] += 1
                return torch.autograd.grad(e, z)[0].to(z.dtype)

        with torch.no_grad():
            states, evals = self.model.sample(contexts, generator, guide=guide, guide_scale=self.guide_scale,
                                              guide_last=self.guide_last, **self.sample_kw)
        return self.output(states, evals + calls["n"], grad_evals=calls["n"])


class IBCSample(ModelMethod):
    """Implicit BC: ``samples`` uniform draws refined by Langevin (``inference='langevin'``) or by
    derivative-free resampling (``'dfo'``), the lowest-energy one kept."""

    stochastic = True

    def __init__(self, space, model, *, inference: str = "langevin", samples: int = 32, langevin_steps: int = 30,
                 step_size: float = 0.01, noise: float = 0.1, dfo_iters: int = 3):
        super().__init__(space, model)
        if inference not in ("langevin", "dfo"):
            raise ConfigError(f"inference must be 'langevin' or 'dfo', got {inference!r}")
        self.kw = dict(method=inference, samples=samples, steps=langevin_steps, step_size=step_size, noise=noise,
                       dfo_iters=dfo_iters)

    def __call__(self, contexts, generator=None) -> MethodOutput:
        with torch.no_grad():
            states, n = self.model.sample(contexts, generator, **self.kw)
        return self.output(states, n, n if self.kw["method"] == "langevin" else 0)
