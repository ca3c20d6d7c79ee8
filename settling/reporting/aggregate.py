"""Aggregate ``experiment=learned`` runs over training seeds, and the comparison table.

``aggregate(runs, names)`` pools the metrics of several learned runs (mean, min, max per row), but
only runs that can be pooled: every run must be an ``experiment=learned`` evaluation under the same
config (contexts, operator, experiment keys: the ``config`` block of metrics.json, except the
keys in ``EVAL_IGNORED``, the training seed among them), whose models were trained under the same
record except their seed, and no seed may be counted twice (the same record and seed is the same
model). Otherwise it raises ``ConfigError`` naming the runs and the key that differs. Context counts and ranges are
read from the runs, never assumed.
"""
from __future__ import annotations

from settling.errors import ConfigError
from settling.tasks.geometric.learned_report import GRID_LABELS
from settling.tasks.geometric.paper_report import PAPER_TABLE

# Evaluation keys that do not change a result, or that vary by design: the training seed (compared on its
# own), where the models lie or come from, where and how it ran, outputs.
EVAL_IGNORED = ("train_seed", "models_dir", "device", "threads", "tensorboard", "figures", "task.data.cache_dir")
# Record keys compared on their own: the seed is what varies between the pooled runs.
TRAIN_IGNORED = ("seed",)
GRID_METRICS = ("valid", "smoothness", "clearance")
HELDOUT_ROWS = ("mean.analytic", "mlp.critic", "mlp.none")
PAPER_CONTEXTS = {"first_seed": 0, "n": 100, "jitter": 0.08}   # the contexts the paper's own counts are over


def flatten_keys(d, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flatten_keys(v, f"{key}."))
        else:
            out[key] = v
    return out


def drop_keys(flat: dict, ignored) -> dict:
    """``flat`` without the ignored keys (and what lies under them) and without the models' checkpoint paths."""
    return {k: v for k, v in flat.items()
            if not any(k == i or k.startswith(i + ".") for i in ignored) and not k.endswith(".checkpoint")}


def key_differences(a: dict, b: dict) -> list[str]:
    missing = object()
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k, missing), b.get(k, missing)
        if va != vb:
            fa = "(absent)" if va is missing else repr(va)
            fb = "(absent)" if vb is missing else repr(vb)
            out.append(f"{k} ({fa} vs {fb})")
    return out


def _pick(run: dict, name: str, *keys: str):
    """run[k1][k2]..., or ConfigError naming the run and the missing entry (keys may contain dots)."""
    node = run
    for part in keys:
        if not isinstance(node, dict) or part not in node:
            raise ConfigError(f"{name}: metrics.json has no '{'.'.join(keys)}' entry; is it a complete "
                              f"experiment={run.get('experiment', 'learned')} run?")
        node = node[part]
    return node


def first_few(items: list[str], n: int = 4) -> str:
    return ", ".join(items[:n]) + (f" and {len(items) - n} more" if len(items) > n else "")


def check_same_config(runs: list[dict], names: list[str], ignored: tuple = EVAL_IGNORED) -> None:
    """ConfigError unless every run was evaluated under the first one's config, but for the keys ``ignored``."""
    ref = drop_keys(flatten_keys(runs[0]["config"]), ignored)
    for r, name in zip(runs[1:], names[1:]):
        diff = key_differences(ref, drop_keys(flatten_keys(r["config"]), ignored))
        if diff:
            raise ConfigError(f"cannot aggregate {names[0]} and {name}: they were evaluated under different "
                              f"configs: {first_few(diff)}")


def check_poolable(runs: list[dict], names: list[str]) -> None:
    """ConfigError unless ``runs`` are learned evaluations under one config whose models differ only in
    their training seed, each seed counted once."""
    for r, name in zip(runs, names):
        if not isinstance(r, dict) or r.get("experiment") != "learned":
            got = r.get("experiment") if isinstance(r, dict) else type(r).__name__
            raise ConfigError(f"{name} is from experiment={got}, not learned")
        for key in ("config", "training.mse.record", "training.critic.record"):
            _pick(r, name, *key.split("."))
    check_same_config(runs, names)
    for role in ("mse", "critic"):
        ref = drop_keys(flatten_keys(runs[0]["training"][role]["record"]), TRAIN_IGNORED)
        seen = {}
        for r, name in zip(runs, names):
            record = r["training"][role]["record"]
            diff = key_differences(ref, drop_keys(flatten_keys(record), TRAIN_IGNORED))
            if diff:
                raise ConfigError(f"cannot aggregate {names[0]} and {name}: their {role} models were trained under "
                                  f"different records (not only the seed): {first_few(diff)}")
            seed = record.get("seed")
            if seed in seen:
                raise ConfigError(f"cannot aggregate: {seen[seed]} and {name} evaluate {role} models trained with the "
                                  f"same record and seed ({seed}), i.e. the same model; each training seed may be "
                                  f"counted once")
            seen[seed] = name


def _same(values: list, names: list[str], what: str):
    for v, name in zip(values[1:], names[1:]):
        if v != values[0]:
            raise ConfigError(f"cannot aggregate {names[0]} and {name}: {what} differs ({values[0]!r} vs {v!r})")
    return values[0]


def _stats(values):
    vals = [v for v in values if v is not None]
    return {"mean": sum(vals) / len(vals), "min": min(vals), "max": max(vals), "values": vals} if vals else None


def aggregate(runs: list[dict], names: list[str] | None = None) -> dict:
    """Mean and range over training seeds of every learned row (runs: metrics of experiment=learned).
    ``names`` label the runs in error messages (default: run 1, run 2, ...)."""
    if not runs:
        raise ConfigError("no learned runs to aggregate")
    names = [str(n) for n in names] if names is not None else [f"run {i + 1}" for i in range(len(runs))]
    if len(names) != len(runs):
        raise ValueError(f"{len(names)} names for {len(runs)} runs")
    check_poolable(runs, names)
    cfg = runs[0]["config"]
    contexts = {k: _pick(runs[0], names[0], "config", "contexts", k) for k in ("first_seed", "n", "jitter")}
    grid0 = _pick(runs[0], names[0], "grid")
    rows = [(p, e) for p in grid0 for e in grid0[p]]
    out = {"n_runs": len(runs), "runs": names, "contexts": contexts, "grid": {}, "heldout": {}, "alignment": {},
           "operator": cfg.get("operator")}
    for p, e in rows:
        key = f"{p}.{e}"
        block = {k: _stats([_pick(r, n, "grid", p, e, k) for r, n in zip(runs, names)]) for k in GRID_METRICS}
        block["n"] = _same([_pick(r, n, "grid", p, e, "n") for r, n in zip(runs, names)], names, f"grid.{key}.n")
        if block["n"] != contexts["n"]:
            raise ConfigError(f"{names[0]}: grid.{key} is over {block['n']} contexts but config.contexts.n is "
                              f"{contexts['n']}; the metrics.json is inconsistent")
        out["grid"][key] = block
    out["heldout_contexts"] = {
        "first_seed": _same([_pick(r, n, "heldout", "first_seed") for r, n in zip(runs, names)], names, "heldout.first_seed"),
        "jitter": _same([_pick(r, n, "heldout", "jitter") for r, n in zip(runs, names)], names, "heldout.jitter")}
    for k in HELDOUT_ROWS:
        s = _stats([_pick(r, n, "heldout", k, "valid") for r, n in zip(runs, names)])
        n_ctx = _same([_pick(r, n, "heldout", k, "n") for r, n in zip(runs, names)], names, f"heldout.{k}.n")
        out["heldout"][k] = None if s is None else {**s, "n": n_ctx}
        out["heldout_contexts"]["n"] = n_ctx
    if all("sweep_learned" in r for r in runs):
        out["sweep_learned_valid"] = _stats([sum(x["valid"] for x in r["sweep_learned"]) for r in runs])
        out["sweep_learned_runs"] = _same([sum(x["n"] for x in r["sweep_learned"]) for r in runs], names,
                                          "the number of learned sweep runs")
    for block in ("all_steps", "constraint_active"):
        a = [_pick(r, n, "alignment", block) for r, n in zip(runs, names)]
        out["alignment"][block] = {
            "delta_raw_median": _stats([x["delta_raw"]["median"] for x in a]),
            "delta_cal_median": _stats([x["delta_cal"]["median"] for x in a]),
            "cosine_median": _stats([x["cosine"]["median"] for x in a]),
            "frac_delta_cal_lt_1": _stats([x["frac_delta_cal_lt_1"] for x in a]),
            "descent_when_held": _stats([x["lemma"]["descent_when_held"] for x in a]),
            "conditions_held": _stats([x["lemma"]["conditions_held"] for x in a]),
        }
    # The mode-preserving samplers, where every run evaluated the same ones.
    common = set.intersection(*[set(r.get("samplers") or {}) for r in runs]) if runs else set()
    out["samplers"] = {}
    out["labels"] = {k: v for r in runs for k, v in (r.get("labels") or {}).items()}
    for k in sorted(common):
        out["samplers"][k] = {
            "valid": _stats([r["samplers"][k]["valid"] for r in runs]),
            "n": _same([r["samplers"][k]["n"] for r in runs], names, f"samplers.{k}.n"),
            "smoothness": _stats([r["samplers"][k]["smoothness"] for r in runs]),
            "net_evals_per_context": _stats([r["samplers"][k].get("net_evals_per_context") for r in runs]),
            "heldout": _stats([(r["heldout"].get("samplers") or {}).get(k, {}).get("valid") for r in runs])}
    out["alpha"] = _stats([_pick(r, n, "alignment", "alpha") for r, n in zip(runs, names)])
    out["proposal_state_l2_to_mean"] = _stats([_pick(r, n, "proposal_distance_to_conditional_mean", "state_l2_mean")
                                               for r, n in zip(runs, names)])
    return out


def check_paper(paper: dict, agg: dict, name: str = "the --paper run") -> None:
    """ConfigError unless ``paper`` is an experiment=paper run on the learned runs' contexts and operator."""
    if not isinstance(paper, dict) or paper.get("experiment") != "paper":
        got = paper.get("experiment") if isinstance(paper, dict) else type(paper).__name__
        raise ConfigError(f"{name} is from experiment={got}, not paper")
    for key in ("mean", "denoise", "descent", "descent_exact", "settling"):
        for field in ("valid", "n", "smoothness"):
            _pick(paper, name, "table", key, field)
    cfg = paper.get("config")
    if not isinstance(cfg, dict):
        raise ConfigError(f"{name}: metrics.json has no 'config' entry, so its contexts are unknown; rerun it")
    diff = key_differences({f"contexts.{k}": v for k, v in agg["contexts"].items()},
                        {f"contexts.{k}": cfg.get("contexts", {}).get(k) for k in agg["contexts"]})
    if agg.get("operator") is not None:
        diff += key_differences(flatten_keys({"operator": agg["operator"]}), flatten_keys({"operator": cfg.get("operator", {})}))
    if diff:
        raise ConfigError(f"{name} was evaluated under another config than the learned runs: {first_few(diff)} "
                          f"(learned vs paper)")


def _context_text(c: dict) -> str:
    last = c["first_seed"] + c["n"] - 1
    seeds = f"seed {c['first_seed']}" if c["n"] == 1 else f"seeds {c['first_seed']}-{last}"
    return f"{c['n']} contexts ({seeds}, jitter {c['jitter']:g})"


def summary_lines(paper: dict | None, agg: dict) -> list[str]:
    """One comparison table: the analytic rows (paper run) and the learned rows (mean [min, max] over seeds)."""

    def rng(s, f="{:.0f}"):
        if s is None:
            return "n/a"
        return f.format(s["mean"]) if s["min"] == s["max"] else f"{f.format(s['mean'])} [{f.format(s['min'])}, {f.format(s['max'])}]"

    if paper is not None:
        check_paper(paper, agg)
    ctx, held_ctx = agg["contexts"], agg["heldout_contexts"]
    on_paper_contexts = all(ctx[k] == v for k, v in PAPER_CONTEXTS.items())
    n = agg["n_runs"]
    lines = [f"Learned rows: mean [min, max] over {n} training seed(s). Success counts out of "
             f"{_context_text(ctx)}; held out: {_context_text(held_ctx)}.", ""]
    if not on_paper_contexts:
        lines += ["The Paper column is left empty: the paper's counts are over 100 contexts (seeds 0-99, "
                  "jitter 0.08), not these.", ""]
    lines += [f"| Method | Success | Paper | Smoothness | Held-out (jitter {held_ctx['jitter']:g}) | "
              "delta_cal median (active) | cosine median (active) |",
              "|---|---|---|---|---|---|---|"]
    if paper is not None:
        for key in ("mean", "denoise", "descent", "descent_exact", "settling"):
            row, ref = paper["table"][key], PAPER_TABLE[key]
            ref_text = "" if ref["valid"] is None or not on_paper_contexts else f"{ref['valid']}/100"
            lines.append(f"| {ref['label']} (analytic) | {row['valid']}/{row['n']} | {ref_text} | "
                         f"{row['smoothness']:.5f} | | | |")
    g = agg["grid"]
    al = agg["alignment"]["constraint_active"]
    for key in ("mlp.none", "mlp.analytic", "mean.critic", "mlp.critic"):
        label = GRID_LABELS[key]
        held = agg["heldout"].get(key)
        delta = rng(al["delta_cal_median"], "{:.3f}") if key == "mlp.critic" else ""   # measured on mlp + critic
        cos = rng(al["cosine_median"], "{:.3f}") if key == "mlp.critic" else ""
        smooth = "n/a" if g[key]["smoothness"] is None else rng(g[key]["smoothness"], "{:.5f}")
        lines.append(f"| {label} | {rng(g[key]['valid'])}/{g[key]['n']} | | {smooth} | "
                     f"{'' if held is None else rng(held) + '/' + str(held['n'])} | {delta} | {cos} |")
    for key, row in (agg.get("samplers") or {}).items():
        held = row["heldout"]
        lines.append(f"| {agg.get('labels', {}).get(key, key)} ({rng(row['net_evals_per_context'], '{:.0f}')} net evals / context) | "
                     f"{rng(row['valid'])}/{row['n']} | | {rng(row['smoothness'], '{:.5f}')} | "
                     f"{'' if held is None else rng(held) + '/' + str(agg['heldout_contexts'].get('n', ''))} | | |")
    if "sweep_learned_valid" in agg:
        lines += ["", f"Learned sweep (mlp + critic): {rng(agg['sweep_learned_valid'])} of "
                      f"{agg['sweep_learned_runs']} runs succeed."]
    lemma = agg["alignment"]["all_steps"]
    lines.append(f"Lemma 2 check: on steps where its conditions hold ({rng(lemma['conditions_held'])} steps), the analytic "
                 f"energy decreased on a fraction {rng(lemma['descent_when_held'], '{:.3f}')} of them.")
    return lines
