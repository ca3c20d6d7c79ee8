"""Every registered method on every task it declares, through the one harness, on tiny inputs.

The registered methods are the files of configs/method/ (built by ``settling.methods.build``)
and the paper's baselines. The learned components are untrained networks of the right shapes:
this checks the plumbing (shapes, finiteness, the task's scoring, the cost accounting), not
quality, which the experiments measure.
"""
import dataclasses
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from settling.config import CONFIG_DIR
from settling.tasks.geometric.paper import baseline_methods
from settling.harness import method_generator, run_methods
from settling.methods.base import MethodOutput
from settling.methods.build import build_method, components_needed
from settling.methods.settling import Settling
from settling.models.critic import CompositionalCritic, MLPCritic
from settling.models.ddpm import DDPM
from settling.models.flow import FlowMatching
from settling.models.ibc import IBCEnergy
from settling.models.mdn import MDN
from settling.models.potential import PotentialDiffusion
from settling.models.proposal import MLPProposal
from settling.operator import OperatorConfig
from settling.tasks.geometric.task import GeometricConfig, GeometricTask
from settling.tasks.slalom.task import SlalomConfig, SlalomTask

SPECS = {p.stem: OmegaConf.load(p) for p in sorted(Path(CONFIG_DIR, "method").glob("*.yaml"))}
TINY_SLALOM = SlalomConfig(k_max=3, train_ks=[2, 3])     # flat models read 3 obstacle slots (4 x 3 features)


def make_task(name):
    if name == "geometric":
        task = GeometricTask(GeometricConfig(state="spline"))
        return task, task.contexts(range(4), 0.08), OperatorConfig(steps=5)
    task = SlalomTask(TINY_SLALOM)
    ctx = task.contexts(range(4), 3)
    ctx = replace(ctx, reference_length=torch.full((4,), 2.0, dtype=torch.float64))
    return task, ctx, OperatorConfig(steps=5, lr=0.004, sigma=0.1, lam_anchor=0.0, anchor_to="proposal",
                                     tie_break="generator")


def components(task):
    torch.manual_seed(0)
    kw = task.model_kwargs()
    small = dict(hidden=8, depth=1, **kw)
    models = {"mse": MLPProposal(**small), "critic": MLPCritic(**small), "mdn": MDN(components=2, **small),
              "ddpm": DDPM(diffusion_steps=50, **small), "ibc": IBCEnergy(**small), "flow": FlowMatching(**small)}
    if kw["features"].get("token_dim"):                         # slalom: the obstacle-set models too
        sets = dict(encoder="set", encoder_width=8, **small)
        models.update({"mse_set": MLPProposal(**sets), "mdn_set": MDN(components=2, **sets),
                       "mdn_set_k16": MDN(components=2, **sets), "mdn_set_w256": MDN(components=2, **sets),
                       "ddpm_set": DDPM(diffusion_steps=50, **sets), "ibc_set": IBCEnergy(**sets),
                       "flow_set": FlowMatching(**sets), "comp_critic": CompositionalCritic(**small),
                       "ibc_set_langevin": IBCEnergy(langevin="ibc", grad_margin=1.0, **sets),
                       "ibc_set_dfo": IBCEnergy(**sets),
                       "potential_set": PotentialDiffusion(diffusion_steps=50, prior_hidden=8, **small)})
    n_features = kw["features"]["dim"]
    demos = models["mse"](torch.zeros(6, n_features, dtype=torch.float64)).double() \
        + 0.1 * torch.randn(6, models["mse"].state_dim, dtype=torch.float64)
    for m in models:
        if hasattr(models[m], "set_normaliser"):
            models[m].set_normaliser(demos)
    for m in models.values():
        m.eval()
    return {"analytic": task.analytic_energy(), "mean": task.mean_proposal(), **models}


def tiny(spec, op):
    """The spec with its own operator steps capped at the tiny operator's (a plumbing check: some method
    files settle for thousands of steps)."""
    spec = OmegaConf.to_container(spec, resolve=True)
    if "steps" in (spec.get("operator") or {}):
        spec["operator"]["steps"] = min(spec["operator"]["steps"], op.steps)
    return spec


def registered(task_name, task, op):
    comps = components(task)
    methods = {}
    for name, spec in SPECS.items():
        if all(comps.get(c) is not None for c in components_needed(spec)):
            m = build_method(tiny(spec, op), comps, task.space, op, f"methods.{name}")
            if m.tasks is None or task_name in m.tasks:
                methods[name] = m
    if task_name == "geometric":
        methods.update(baseline_methods())
    return methods, comps


@pytest.mark.parametrize("task_name", ["geometric", "slalom"])
def test_every_registered_method_runs_on_every_task_it_declares(task_name):
    task, ctx, op = make_task(task_name)
    methods, _ = registered(task_name, task, op)
    # Every method file runs on both path tasks, except those whose models read the obstacles as a set
    # (slalom's context layout) or compose over them; the paper's baselines only on the paper's task.
    set_based = {n for n, spec in SPECS.items() if any("_set" in c or c == "comp_critic"
                                                        for c in components_needed(spec))}
    assert set(SPECS) - (set_based if task_name == "geometric" else set()) <= set(methods)
    assert set_based and (task_name == "geometric") == (not set_based & set(methods))
    assert ("denoise" in methods) == (task_name == "geometric")
    rows, raw = run_methods(task, methods, ctx, generator=lambda n: method_generator(n))
    for name, row in rows.items():
        out = raw[name]["output"]
        assert isinstance(out, MethodOutput)
        assert out.paths.shape[0] == len(ctx) and out.paths.shape[-1] == 2
        assert torch.isfinite(out.paths).all(), name
        assert raw[name]["valid"].dtype == torch.bool and raw[name]["valid"].shape == (len(ctx),)
        assert row["net_evals_per_context"] >= 0 and row["timing"]["wall_s"] >= 0


@pytest.mark.parametrize("task_name", ["geometric", "slalom"])
def test_settling_counts_its_network_evaluations(task_name):
    """A learned energy costs one network evaluation per step, plus the proposal's one; the final
    gradient at s(K), computed only for the convergence statistic, is not counted."""
    task, ctx, op = make_task(task_name)
    comps = components(task)
    calls = {"critic": 0}
    critic = comps["critic"]
    critic.register_forward_hook(lambda *a: calls.__setitem__("critic", calls["critic"] + 1))
    method = Settling(task.space, comps["mse"], critic, op)
    out = method(ctx, torch.Generator().manual_seed(0))
    assert calls["critic"] == op.steps + 1                         # one per step, and the final statistic
    assert out.net_evals == 1 + op.steps and out.grad_evals == op.steps
    analytic = Settling(task.space, comps["mse"], comps["analytic"], op)(ctx, torch.Generator().manual_seed(0))
    assert analytic.net_evals == 1 and analytic.grad_evals == op.steps


def test_a_generator_tie_break_without_a_generator_names_the_setting():
    from settling.errors import ConfigError
    task, ctx, op = make_task("slalom")
    comps = components(task)
    with pytest.raises(ConfigError, match="tie_break=generator"):
        Settling(task.space, comps["mse"], comps["analytic"], op)(ctx)


def test_a_method_spec_naming_an_unknown_component_is_a_config_error():
    from settling.errors import ConfigError
    task, ctx, op = make_task("geometric")
    spec = OmegaConf.create({"_target_": "settling.methods.settling.Settling", "proposal": "mse", "constraint": "nope"})
    with pytest.raises(ConfigError, match="methods.bad.constraint"):
        build_method(spec, components(task), task.space, op, "methods.bad")


def test_method_streams_depend_on_the_method_name_alone():
    """A method's generator is a function of (name, K, draw) only: listing another method beside it
    (or renaming one) moves no other method's draws. Checked against sha256 computed here."""
    import hashlib
    digest = hashlib.sha256(b"sample-mdn-flat/6/1").digest()
    expected = torch.Generator().manual_seed(int.from_bytes(digest[:8], "little") & (2 ** 63 - 1))
    assert torch.equal(torch.rand(4, generator=method_generator("sample-mdn-flat", k=6, draw=1)),
                       torch.rand(4, generator=expected))
    draws = {(n, k, d): torch.rand(2, generator=method_generator(n, k=k, draw=d)) for n in ("a", "b")
             for k in (2, 6) for d in (0, 1)}
    assert len({tuple(v.tolist()) for v in draws.values()}) == len(draws)


def test_a_methods_own_draws_are_checked_and_override_the_experiments():
    """``draws`` in a method spec: an integer >= 1 or null (the experiment's draws); refused on a multi-start
    method (its starts are its N) and, when > 1, on a method whose draws would not differ."""
    from settling.errors import ConfigError
    from settling.methods.build import check_draws, check_method, draws
    spec = {"_target_": "settling.methods.settling.Settling", "proposal": "mean", "constraint": "analytic"}
    comps, op = {"mean", "analytic"}, OperatorConfig()
    check_method({**spec, "draws": 1}, comps, op, "methods.s")
    assert draws({**spec, "draws": 1}, 4) == 1 and draws(spec, 4) == 4 and draws({**spec, "draws": None}, 3) == 3
    for bad in (0, 1.5, True, "2"):
        with pytest.raises(ConfigError, match=r"methods\.s\.draws must be an integer >= 1"):
            check_method({**spec, "draws": bad}, comps, op, "methods.s")
    multi = {**spec, "_target_": "settling.methods.multistart.MultiStartSettling", "starts": 4}
    check_method(multi, comps, op, "methods.m")
    with pytest.raises(ConfigError, match=r"methods\.m\.draws cannot be set on a multi-start method"):
        check_method({**multi, "draws": 2}, comps, op, "methods.m")

    class Fixed:
        stochastic = False
    check_draws({"f": {"draws": 1}}, {"f": Fixed()}, "methods")
    with pytest.raises(ConfigError, match=r"methods\.f\.draws is 3, but f is deterministic"):
        check_draws({"f": {"draws": 3}}, {"f": Fixed()}, "methods")


def test_a_multi_starts_proposal_may_name_a_list_of_samplers_each_checked_and_resolved():
    from settling.errors import ConfigError
    from settling.methods.build import check_method
    spec = {"_target_": "settling.methods.multistart.MultiStartSettling", "proposal": ["mdn", "nearest"],
            "constraint": "analytic", "starts": 2}
    comps, op = {"mdn", "nearest", "analytic"}, OperatorConfig()
    check_method(spec, comps, op, "methods.m")
    assert components_needed(spec) == ["mdn", "nearest", "analytic"]
    with pytest.raises(ConfigError, match=r"methods\.m\.proposal must name one of .* got 'nearst'"):
        check_method({**spec, "proposal": ["mdn", "nearst"]}, comps, op, "methods.m")

    class Sampler:
        def sample(self, context, generator=None):
            return None, 1
    from settling.states import Euclidean
    a, b, energy = Sampler(), Sampler(), torch.nn.Module()
    built = build_method(spec, {"mdn": a, "nearest": b, "analytic": energy}, Euclidean(3), op, "methods.m")
    alone = build_method({**spec, "proposal": "mdn"}, {"mdn": a, "analytic": energy}, Euclidean(3), op, "methods.m")
    assert built.samplers == [a, b] and alone.samplers == [a] and alone.sampler is a


def test_methods_on_one_stream_settle_the_same_starts_drawn_once():
    """A spec's ``stream`` names another method: both draw that method's stream, so on the same contexts they settle
    the same starts. The shared ``DrawCache`` samples them once and changes no number: the second method's output is
    bit-identical to its run without the cache on the same stream."""
    from settling.methods.multistart import DrawCache
    task, ctx, op = make_task("slalom")
    comps = components(task)
    calls = []
    ddpm = comps["ddpm_set"]
    sample = ddpm.sample
    ddpm.sample = lambda *a, **kw: (calls.append(1), sample(*a, **kw))[1]
    names = ("settle-ddpm16-comp-tol", "settle-ddpm16-analytic-fixed")
    built = {n: build_method(tiny(SPECS[n], op), comps, task.space, op, f"methods.{n}") for n in names}
    assert built[names[1]].stream == names[0] and built[names[0]].stream is None
    alone = built[names[1]](ctx, method_generator(names[0]))       # no cache: its own draws of that stream
    assert len(calls) == 1
    cache = DrawCache()
    for m in built.values():
        m.draw_cache = cache
    _, raw = run_methods(task, built, ctx, generator=lambda n: method_generator(n))
    assert len(calls) == 2 and cache.hits == 1                     # the second method's starts came from the cache
    first, second = (raw[n]["info"] for n in names)
    assert torch.equal(first["all_starts"], second["all_starts"])
    assert torch.equal(raw[names[1]]["waypoints"], alone.paths)
    other = build_method(tiny(SPECS["settle-ddpm16-comp-k12"], op), comps, task.space, op, "m")
    other.stream = None                                             # its own stream: other starts
    assert not torch.equal(other(ctx, method_generator("settle-ddpm16-comp-k12")).info["all_starts"],
                           first["all_starts"])


def test_the_draw_cache_keys_a_draw_by_content_never_by_a_summary():
    """Two variants of one method on the same stream (the compute sweep's 8 and 16 starts) must not share draws;
    and contexts that differ in one number inside a tensor too large to print whole are different keys."""
    from settling.methods.multistart import DrawCache, _digest
    task, ctx, op = make_task("slalom")
    m = build_method(tiny(SPECS["settle-ddpm16-comp-tol"], op), components(task), task.space, op, "m")
    m.draw_cache = DrawCache()
    for n in (8, 16, 8):
        out = m.variant(starts=n)(ctx, method_generator("m"))
        assert out.info["all_starts"].shape[:2] == (len(ctx), n)
    assert m.draw_cache.hits == 1                                  # the second 8-start run only
    big = task.contexts(range(300), 3)
    first = [f for f in dataclasses.fields(big) if isinstance(getattr(big, f.name), torch.Tensor)
             and getattr(big, f.name).is_floating_point() and getattr(big, f.name).numel() > 1000][0]
    bumped = getattr(big, first.name).clone()
    bumped.view(-1)[bumped.numel() // 2] += 1e-9
    changed = dataclasses.replace(big, **{first.name: bumped})
    assert repr(getattr(changed, first.name)) == repr(getattr(big, first.name))   # what a repr key would confuse
    assert _digest(changed) != _digest(big) and _digest(big) == _digest(dataclasses.replace(big))
    with pytest.raises(TypeError, match="cannot key a draw on a object"):
        _digest(object())


@pytest.mark.parametrize("value, needle", [("nope", r"methods\.a\.stream must name one of the methods \['a', 'b'\]"),
                                           ("", r"methods\.a\.stream must name a method"),
                                           (3, r"methods\.a\.stream must name a method")])
def test_a_stream_that_names_no_method_is_refused_before_anything_trains(tmp_path, value, needle):
    from settling.components import Components
    from settling.errors import ConfigError
    task, _, op = make_task("geometric")
    spec = {"_target_": "settling.methods.settling.Settling", "proposal": "mean", "constraint": "analytic"}
    comps = Components(task, op, {}, {"a": {**spec, "stream": value}, "b": spec}, models_dir=tmp_path, seed=0)
    with pytest.raises(ConfigError, match=needle):
        comps.check(["a"])
    Components(task, op, {}, {"a": {**spec, "stream": "b"}, "b": spec}, models_dir=tmp_path, seed=0).check(["a"])
