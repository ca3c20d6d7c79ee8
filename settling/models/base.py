"""What every learned model shares: the plug-in interface, the MLP, and the context encoders.

A model is a plug-in. Its config names its class (``_target_``) and its sizes; the task adds what
every model of it needs (``Task.model_kwargs()``: ``space``, the state space's spec, and
``features``, the layout of ``context.features()``). The one trainer then calls, whatever the model:

    model.prepare(train)              # one-time setup from the training data (a normaliser)
    loss, logs = model.loss(batch, generator)
    scores = model.score(heldout)     # held-out metrics, {name: float}

``data`` says which training data of the task it learns from ('demonstrations' or 'critic_pairs').
A checkpoint stores the model's config; ``settling.models.registry`` rebuilds it, and only as a model class of
this package (a checkpoint is data, and what it names is checked before anything is built).

How a model reads the features is its ``encoder``:

- ``flat``: the feature vector as it is, into an MLP. A flat model is built for a fixed width; contexts
  with fewer token slots are zero-padded, ones with more real tokens are refused (``Unsupported``);
- ``set``: the features as a set of tokens (``features.token_dim`` numbers each, the last a mask),
  through ``SetEncoder``: permutation-invariant, masked, defined for any number of tokens. A task whose
  contexts also have numbers of their own (the Panda's start and goal) puts ``features.global_dim`` of
  them first; they pass beside the pooled tokens.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from settling.errors import ConfigError, Unsupported, require
from settling.states import make_state_space

ACTIVATIONS = {"silu": nn.SiLU, "softplus": nn.Softplus, "tanh": nn.Tanh, "gelu": nn.GELU}
ENCODERS = ("flat", "set")


def mlp(d_in: int, d_out: int, hidden: int, depth: int, activation: str) -> nn.Sequential:
    require(activation in ACTIVATIONS, "activation", f"one of {sorted(ACTIVATIONS)}", activation)
    layers, d = [], d_in
    for _ in range(depth):
        layers += [nn.Linear(d, hidden), ACTIVATIONS[activation]()]
        d = hidden
    layers.append(nn.Linear(d, d_out))
    return nn.Sequential(*layers)


def time_embedding(t: torch.Tensor, dim: int = 16) -> torch.Tensor:
    """(B, dim) sines and cosines of the time t (B,) at geometric frequencies 1 .. 1/1000."""
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, dtype=torch.float32) / half)
    arg = t.float()[:, None] * freqs[None]
    return torch.cat((arg.sin(), arg.cos()), dim=1)


def features_of(context) -> torch.Tensor:
    return context.features() if hasattr(context, "features") else context


def check_sizes(**sizes) -> None:
    """ConfigError naming the first size below 1 (a zero-width or zero-depth network learns nothing)."""
    for key, v in sizes.items():
        require(isinstance(v, int) and v >= 1, key, "an integer >= 1", v)


class Model(nn.Module):
    """Base class of every learned model; see the module docstring for the interface."""

    data = "demonstrations"

    def prepare(self, train) -> None:
        """One-time setup from the training data, before the first step (default: nothing)."""

    def loss(self, batch, generator: torch.Generator) -> tuple[torch.Tensor, dict]:
        raise NotImplementedError

    def score(self, heldout) -> dict:
        raise NotImplementedError


class Proposal(Model):
    """A point estimate pi(c) -> state (B, D): what Settling starts from."""


# --- context encoders -------------------------------------------------------------------------------
class FlatEncoder(nn.Module):
    """The features as they are, (B, n_features). Wider features are accepted only when the extra token
    slots are padding (all zero); narrower ones are zero-padded."""

    def __init__(self, n_features: int, token_dim: int | None = None):
        super().__init__()
        self.n_features = self.out_dim = int(n_features)
        self.token_dim = token_dim

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        F, n = feats.shape[1], self.n_features
        if F == n:
            return feats
        if F < n:
            return torch.cat((feats, feats.new_zeros(feats.shape[0], n - F)), 1)
        if bool((feats[:, n:] != 0).any()):
            t = self.token_dim or 1
            raise Unsupported(f"a flat model reads {n} context features ({n // t} obstacle slots); these contexts "
                              f"have {F} ({F // t} slots) with real obstacles beyond slot {n // t}")
        return feats[:, :n]


class SetEncoder(nn.Module):
    """A set of tokens (B, T K), T numbers each with a mask last, -> (B, 2 width), for any K (DeepSets).

    Each token is an MLP of its values (scaled by ``token_scale``) and of its gaps to the previous and
    the next token in the order of its first value (0 at the ends), so a token knows its neighbours;
    the tokens are pooled by a masked mean and a masked max, both bounded whatever K is. Padding never
    enters, so the output depends neither on it nor on the order of the slots. (Attention pooling
    reached the same MDN likelihood with a forward and backward pass about 5x as slow on a CPU: its
    small batched matmuls.)
    """

    def __init__(self, width: int = 64, depth: int = 2, activation: str = "silu", *, token_dim: int = 4,
                 token_scale=(1.0, 4.0, 8.0), global_dim: int = 0):
        super().__init__()
        self.token_dim, self.global_dim = int(token_dim), int(global_dim)
        values = self.token_dim - 1
        require(len(token_scale) == values, "features.token_scale", f"{values} numbers (one per token value)",
                list(token_scale))
        self.token = mlp(values + 4, width, width, depth, activation)
        self.register_buffer("in_scale", torch.tensor([float(v) for v in token_scale]), persistent=False)
        self.out_dim = 2 * width + self.global_dim

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        G = self.global_dim
        if G:
            return torch.cat((self.pool(feats[:, G:]), feats[:, :G]), 1)
        return self.pool(feats)

    def pool(self, feats: torch.Tensor) -> torch.Tensor:
        B, T = feats.shape[0], self.token_dim
        if feats.shape[1] % T:
            raise Unsupported(f"a set encoder reads {T} features per token; got {feats.shape[1]} features")
        o = feats.reshape(B, -1, T)
        real = o[..., -1] > 0                                                    # (B, K)
        if bool((~real).all(1).any()):
            raise Unsupported("a set encoder needs at least one token per context")
        # Order among the real tokens by the first value (padding last), then each one's gaps to its neighbours.
        key = torch.where(real, o[..., 0], torch.full_like(o[..., 0], float("inf")))
        order = key.argsort(1)
        xyr = torch.gather(o[..., :T - 1], 1, order[..., None].expand(-1, -1, T - 1)) * self.in_scale
        m = torch.gather(real, 1, order).to(feats.dtype)
        # gap j: token j+1 minus token j, 0 unless both are real; token j's previous gap is j-1, next is j
        gaps = (xyr[:, 1:, :2] - xyr[:, :-1, :2]) * (m[:, 1:] * m[:, :-1])[..., None]  # (B, K-1, 2)
        end = xyr.new_zeros(B, 1, 2)
        h = self.token(torch.cat((xyr, torch.cat((end, gaps), 1), torch.cat((gaps, end), 1)), -1))  # (B, K, width)
        mean = (h * m[..., None]).sum(1) / m.sum(1, keepdim=True)
        mx = h.masked_fill(m[..., None] <= 0, float("-inf")).amax(1)
        return torch.cat((mean, mx), 1)


def make_encoder(kind: str, features: dict, width: int = 64) -> nn.Module:
    require(kind in ENCODERS, "encoder", f"one of {ENCODERS}", kind)
    if kind == "flat":
        return FlatEncoder(features["dim"], features.get("token_dim"))
    if features.get("token_dim") is None:
        raise ConfigError("encoder=set needs a task whose contexts are sets of tokens (features.token_dim); "
                          "this task's features are a plain vector: use encoder=flat")
    check_sizes(encoder_width=width)
    return SetEncoder(width, token_dim=features["token_dim"], token_scale=features["token_scale"],
                      global_dim=features.get("global_dim", 0))


# --- the plumbing of the generative baselines -------------------------------------------------------
class FreeStateModel(Model):
    """A model of the state's free (unpinned) coordinates, standardised by the training demonstrations'
    mean and std (buffers saved with the model); ``full_state`` puts the pinned coordinates back."""

    def __init__(self, space: dict, features: dict, encoder: str = "flat", encoder_width: int = 64):
        super().__init__()
        self.encoder = make_encoder(encoder, features, encoder_width)
        self.space = make_state_space(**space)
        self.register_buffer("free", self.space.interior(), persistent=False)
        pinned = torch.zeros(self.space.dim, dtype=torch.float64) if self.space.pin is None else self.space.pin.values
        self.register_buffer("pinned_values", pinned, persistent=False)
        self.n_free = int(self.free.sum())
        self.state_dim = self.space.dim
        self.register_buffer("loc", torch.zeros(self.n_free))
        self.register_buffer("scale", torch.ones(self.n_free))

    def prepare(self, train) -> None:
        self.set_normaliser(train.states)

    def set_normaliser(self, states: torch.Tensor) -> None:
        free = states[:, self.free].float()
        self.loc.copy_(free.mean(0))
        self.scale.copy_(free.std(0).clamp_min(1e-3))

    def to_z(self, states: torch.Tensor) -> torch.Tensor:
        return (states[:, self.free].float() - self.loc) / self.scale

    def full_state(self, z: torch.Tensor) -> torch.Tensor:
        out = self.pinned_values.to(torch.float64).expand(z.shape[0], -1).clone()
        out[:, self.free] = (z * self.scale + self.loc).double()
        return out

    def encode(self, feats: torch.Tensor) -> torch.Tensor:
        """Raw features (B, F) -> the encoded context (B, encoder.out_dim) the network reads, in its dtype."""
        return self.encoder(feats.to(next(self.net.parameters()).dtype))

    def feats(self, context) -> torch.Tensor:
        """The encoded context of a context (or of its raw features)."""
        return self.encode(features_of(context))
