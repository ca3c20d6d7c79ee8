"""Analyses of Settling runs that the learned experiments share: the class coverage of repeated draws, what a
multi-start selection left on the table, and where a DDPM chain loses its samples' success."""
from __future__ import annotations

import torch

from settling.errors import ConfigError
from settling.methods.base import MethodOutput, nonfinite_rows
from settling.methods.multistart import pick_start
from settling.stats import quantiles


def anchors_metrics(valid, collision, paths) -> dict:
    """The metrics of the planning anchors over N samples per context (``valid``, ``collision``: (B, N);
    ``paths``: (B, N, W, 2)): solved when any sample is valid (any-of-N), the share of samples that are
    valid ("free"), collision intensity (the share of waypoints in collision, over all samples) and
    waypoint variance (diversity: the variance over the N samples of each waypoint, summed over x and y,
    averaged over waypoints and contexts). A sample holding a NaN or inf (a diverged run) counts as invalid;
    the variance is taken over the contexts whose N samples are all finite (None if none are), and
    ``diverged_samples`` says how many samples were not."""
    finite = torch.isfinite(paths.flatten(2)).all(-1)                        # (B, N)
    whole = finite.all(1)
    variance = paths[whole].double().var(1, unbiased=False).sum(-1).mean() if whole.any() else None
    return {"n": int(valid.shape[1]), "any_of_n": float(valid.any(1).double().mean()),
            "free_fraction": float(valid.double().mean()), "collision_intensity": float(collision.double().mean()),
            "waypoint_variance": None if variance is None else float(variance),
            "diverged_samples": int((~finite).sum())}


def class_coverage(task, method, ctx, draws: list, first: dict, demo_classes: float) -> dict:
    """Distinct valid homotopy classes reached per context over the draws (``draws``: generators of draw 1, 2,
    ...; draw 0 is ``first``, the per-context metrics of the main run), and the anchors' metrics over them."""
    codes, valid = [first["code"]], [first["valid"]]
    collision, paths = [first["collision_intensity"]], [first["waypoints"]]
    for gen in draws:
        out = method(ctx, gen)
        sc = task.score(out, ctx)
        codes.append(sc["code"])
        valid.append(sc["valid"])
        collision.append(sc["collision_intensity"])
        paths.append(out.paths)
    codes, valid = torch.stack(codes, 1), torch.stack(valid, 1)                     # (B, draws)
    distinct = torch.tensor([len(set(c[v].tolist())) for c, v in zip(codes, valid)], dtype=torch.float64)
    return {"draws": len(draws) + 1, "classes_mean": float(distinct.mean()), "demo_classes_mean": demo_classes,
            "success_over_draws": float(valid.double().mean()),
            "anchors": anchors_metrics(valid, torch.stack(collision, 1), torch.stack(paths, 1))}


def multistart_diagnostics(task, raw: dict, ctx) -> dict:
    """What the lowest-energy selection of a multi-start method left on the table: the share of contexts
    where any start settled valid (the oracle's success, the anchors' any-of-N success), and how many
    distinct valid classes the starts reached."""
    paths, div = raw["info"]["all_paths"], raw["info"]["all_diverged"]                # (B, N, W, 2), (B, N)
    if "ran" in raw["info"] and not bool(raw["info"]["ran"].all()):
        raise ConfigError("these diagnostics read every start of every context: a multi-start method with "
                          "rounds > 1 settles more starts for some contexts only (set rounds: 1)")
    B, N = div.shape
    rep = ctx[torch.arange(B).repeat_interleave(N)]
    flat = paths.reshape(B * N, *paths.shape[2:])
    sc = task.score(MethodOutput(flat, div.reshape(-1)), rep)
    valid, codes = sc["valid"].reshape(B, N), sc["code"].reshape(B, N)
    distinct = [len(set(c[v].tolist())) for c, v in zip(codes, valid)]
    out = {"starts": N, "oracle_success": float(valid.any(1).double().mean()),
           "valid_starts_mean": float(valid.double().mean()), "valid_classes_mean": float(sum(distinct) / B),
           "anchors": anchors_metrics(valid, sc["collision_intensity"].reshape(B, N), paths)}
    if "all_starts" in raw["info"] and "picked" in raw["info"]:
        starts = raw["info"]["all_starts"].flatten(0, 1)                                  # (B N, D) states
        before = task.score(MethodOutput(task.space.decode(starts), nonfinite_rows(starts)), rep)["valid"].reshape(B, N)
        pick = raw["info"]["picked"].to(torch.long).cpu()
        picked = valid[torch.arange(B), pick]
        out["failures"] = failure_split(before, valid, picked)
        if raw["info"].get("scores"):
            out["by_select"] = by_select(raw["info"], valid)
        if "energy" in raw["info"]:
            out["failures"]["selection_detail"] = selection_detail(
                raw["info"]["energy"].reshape(B, N).double().cpu(), valid, pick,
                {k: sc[k].reshape(B, N) for k in ("collision_intensity", "length_ratio") if k in sc})
    return out


RULES = (("energy",), ("max_term",), ("max_term", "energy"))    # the ``select`` rules ``by_select`` compares


def by_select(info: dict, valid: torch.Tensor) -> dict:
    """The validity of the start each ``select`` rule of ``RULES`` would have picked among the same settled starts
    (``valid``: (B, N)), for the rules whose scores the run recorded (``info['scores']``), keyed by the rule's
    names joined by commas; the method's own verdict, if any, still ranks first."""
    scores, rows = {k: v.double().cpu() for k, v in info["scores"].items()}, torch.arange(len(valid))
    free = None if info.get("verdict") is None else info["verdict"].cpu()
    return {",".join(rule): float(valid[rows, pick_start(scores["energy"], free, [scores[n] for n in rule])]
                                  .double().mean()) for rule in RULES if all(n in scores for n in rule)}


def selection_detail(energy, valid, pick, per_start: dict) -> dict:
    """On the contexts lost to selection (some settled start valid, an invalid one returned): how far the
    returned path's final energy is below the best valid start's (``energy_gap``: p0, p50, p100; >= 0 when the
    lowest energy picks), and the returned paths' ``per_start`` metrics ((B, N) each: the task's collision
    intensity and length ratio, where it has them)."""
    rows = torch.arange(len(pick))
    lost = lost_to_selection(valid, valid[rows, pick])
    out = {"contexts": int(lost.sum())}
    if not bool(lost.any()):
        return out
    best_valid = torch.where(valid, energy, torch.full_like(energy, float("inf"))).amin(1)
    out["energy_gap"] = quantiles((best_valid - energy[rows, pick])[lost], (0, 50, 100))
    for key, v in per_start.items():
        out[f"picked_{key}"] = quantiles(v[rows, pick][lost].double(), (0, 50, 100))
    return out


def failure_split(before, after, picked) -> dict:
    """The failures of a multi-start row split three ways, disjoint, summing to the contexts it got wrong
    (``before``, ``after``: (B, N) validity of each start before and after settling; ``picked``: (B,) validity
    of the path returned): no start valid before settling or after (``no_start``: the starts bound it); some
    start valid before, none after (``settling_broke``); some start valid after, another picked
    (``selection``). Counts, and the starts' any-of-N before and after settling."""
    b_any, a_any = before.any(1), after.any(1)
    failed = ~picked
    parts = {"no_start": failed & ~b_any & ~a_any, "settling_broke": failed & b_any & ~a_any,
             "selection": lost_to_selection(after, picked)}
    assert int(sum(int(v.sum()) for v in parts.values())) == int(failed.sum())
    return {"n": int(len(picked)), "failed": int(failed.sum()), **{k: int(v.sum()) for k, v in parts.items()},
            "starts_any_before": float(b_any.double().mean()), "starts_any_after": float(a_any.double().mean())}


def lost_to_selection(after, picked) -> torch.Tensor:
    """(B,) bool: some start is valid after settling (``after``, (B, N)), but the returned path (``picked``) is not."""
    return ~picked & after.any(1)


def denoising_trace(task, model, ctx, generator, steps) -> list[dict]:
    """Along one DDPM chain of ``steps`` denoising steps: the validity of the state predicted for t = 0 from
    z_t and of z_t itself, and the final sample's. If the prediction is valid more often mid-chain than the
    final sample, the last steps lose it."""
    trace = []
    final, _ = model.sample(ctx, generator, steps=steps, trace=trace)
    rows = []
    for t, x0_hat, zt in trace + [(0, final, final)]:
        valid = {n: task.score(MethodOutput(task.space.decode(x.double()), nonfinite_rows(x)), ctx)["valid"]
                 for n, x in (("x0_hat", x0_hat), ("z_t", zt))}
        rows.append({"t": int(t), "x0_hat_success": float(valid["x0_hat"].double().mean()),
                     "z_t_success": float(valid["z_t"].double().mean())})
    return rows


def denoising_diagnosis(task, methods: dict, ctx, steps_list, heldout, generator_of) -> dict:
    """For each DDPM sampling method: ``denoising_trace`` at each number of denoising steps in ``steps_list``
    (up to the model's diffusion steps), and its held-out epsilon error along t."""
    out = {}
    for name, method in methods.items():
        model = method.model
        out[name] = {"trace": {str(n): denoising_trace(task, model, ctx, generator_of(name), n)
                               for n in steps_list if n <= model.T},
                     "eps_mse_by_t": model.eps_error_by_t(heldout)}
    return out

