"""The semantic experiment's report: the illustrations' checks, the risk-commitment rows, and the embedding
measurement's table and finding (built from its numbers)."""
from __future__ import annotations

from settling.reporting.reporter import Reporter


def finding(r: dict) -> str:
    """The plain statement of what (b) shows, built from its numbers."""
    t = r["transition"]
    if t["location_median_flip"] is None:
        return "No item switched from the ground truth to the hard distractor over lambda in [0, 1]: no transition."
    lo, hi = t["bootstrap_95"]
    iqr = t["flip_iqr"]
    disc = t["items_discontinuous"]
    same = r["argmax_agreement"]
    return (
        f"Per item, settling (alpha = {r['alpha']}) switches branch abruptly: the committed order parameter "
        f"p_gt - p_hard jumps by more than 1 within one lambda step ({t['grid_step']:.3f}) for {disc}/{r['n_items']} items "
        f"(static aggregation: {t['items_discontinuous_static']}/{r['n_items']}; median largest step "
        f"{t['median_jump_settled']:.2f} vs {t['median_jump_static']:.2f}). The switch sits where the similarity order "
        f"of the two readings flips (max distance {t['flip_settled_vs_similarity_max_abs']:.3f} in lambda), so it is a "
        f"first-order branch switch at a crossing of the evidence, not a square-root pitchfork. Over the set there is no "
        f"common threshold: the switch points spread over an interquartile range [{iqr[0]:.2f}, {iqr[1]:.2f}]; their "
        f"median is lambda* = {t['location_median_flip']:.3f} (95% bootstrap [{lo:.3f}, {hi:.3f}], {t['items_flipping']} "
        f"items). Settling picks the same candidate as static aggregation for {100 * same:.1f}% of (item, lambda) "
        f"pairs, so it does not raise accuracy; it turns the static, shrinking margin into commitment, including "
        f"confident commitment to the hard distractor past each item's switch point.")


def report(reporter: Reporter, m: dict, cfg) -> None:
    sc, T = cfg.semantic, cfg.task.temperature
    a1, a2, a3, a4 = m["pitchfork"], m["instance"], m["risk_commitment"], m["commitment_pitchfork"]
    reporter.section("Semantic (a): illustrations run through settle (not measurements)", [
        f"- Analytical reference m(lambda) = {sc.m0} + {sc.beta} sqrt([lambda - {sc.lambda_c}]+), settled on the "
        f"pitchfork normal form: max abs error {a1['max_abs_error']:.1e} away from lambda_c. Illustrative values.",
        f"- Two-stage instance (scores {a2['scores']}, T = {T}, alpha = {sc.alpha}): stage 1 reaches the "
        f"calibrated softmax(s/T) to {a2['stage1_max_abs_error']:.1e}; weights "
        f"{[round(v, 3) for v in a2['p_stage1']]} -> {[round(v, 3) for v in a2['p_settled']]}.",
        f"- Commitment pitchfork, two equal scores: the ambiguous state loses stability in alpha bracket "
        f"{a4['alpha_c_bracket']} (closed form alpha_c = 1); branch vs Curie-Weiss brentq max abs error "
        f"{a4['max_abs_error']:.1e}.",
        "", "| alpha | decisiveness | committed | wrong commitments | accuracy |", "|---|---|---|---|---|",
        f"| static | {a3['static']['decisiveness']:.3f} | {a3['static']['committed']:.3f} | "
        f"{a3['static']['wrong_commit_rate']:.3f} | {a3['static']['accuracy']:.3f} |",
        *[f"| {r['alpha']:g} | {r['decisiveness']:.3f} | {r['committed']:.3f} | {r['wrong_commit_rate']:.3f} | "
          f"{r['accuracy']:.3f} |" for r in a3["curve"]],
        "", f"Risk-commitment rows: a synthetic population of {a3['n']} candidate sets ({a3['note']})."])
    b = m["embedding"]
    if b["skipped"]:
        reporter.section("Semantic (b): measured with all-MiniLM-L6-v2", [f"SKIPPED: {b['reason']}"])
        return
    t = b["transition"]
    L = b["lambda"]
    pick = [0, len(L) // 4, len(L) // 2, (3 * len(L)) // 4, len(L) - 1]
    lines = ["| lambda | static accuracy | settled accuracy | static top-2 margin | settled top-2 margin | "
             "settled committed |", "|---|---|---|---|---|---|"]
    for j in pick:
        lines.append(f"| {L[j]:.3f} | {b['static']['accuracy'][j]:.3f} | {b['settled']['accuracy'][j]:.3f} | "
                     f"{b['static']['margin'][j]:.3f} | {b['settled']['margin'][j]:.3f} | {b['settled']['committed'][j]:.3f} |")
    reporter.section("Semantic (b): measured with all-MiniLM-L6-v2", [
        f"{b['n_items']} items x {b['candidates_per_item']} candidates, lambda grid of {len(L)}, T = {b['temperature']}, "
        f"alpha = {b['alpha']}; stage 1 equals static aggregation to {b['stage1_equals_static_max_abs_error']:.1e}.",
        f"Transition (median switch point of settling): lambda* = {t['location_median_flip']:.3f} "
        f"(95% bootstrap [{t['bootstrap_95'][0]:.3f}, {t['bootstrap_95'][1]:.3f}], {t['bootstrap']} resamples of items).",
        "", *lines, "",
        f"Finding: {b['finding']}"])
