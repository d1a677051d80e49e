"""`python -m evaluate ablations`: the paper's ablation study (its Table 3) on the cell.

LP0AP1 (or `--policy`, e.g. aep) in full and with one of the paper's additions switched off, each
a variant of the policy with its own override (`evaluate.reporting.paper_numbers.TABLE3_OVERRIDES`):

    lp0ap1                 full                 the paper's "LP0AP1"
    lp0ap1-no_recovery     policy.recovery=false   "No Recovery"
    lp0ap1-no_recentering  policy.recenter=false   "No Recentering"
    lp0ap1-no_shrinking    policy.shrink=false     "No Shrinking"

All four run the flattening protocol from the same seeded crumples (trial i of every variant is
paired), into one evaluation directory with a log directory per variant (`logs/<variant>/`).
table.md is Table 3's layout, the paper's numbers beside ours, with each ablation's paired
per-trial differences from the full policy.
"""

from __future__ import annotations

from omegaconf import OmegaConf

from collect.compose import compose, policy_class, policy_names, policy_target
from collect.recording.splits import UNRECORDED, stream_text
from evaluate.reporting import paper_numbers
from evaluate.reporting.summary import OUTPUTS_NOTE, mean_sd, paper_pm, pm
from evaluate.reporting.summary import paired as summary_paired
from evaluate.running.protocol import StopRule
from evaluate.running.settings import (
    Settings,
    UsageError,
    Variant,
    _override_key,
    checkpoint_mark,
    parse_settings,
)

FULL = "full"
FULL_ROW = "LP0AP1"  # Table 3's row of the full policy


def slug(row: str) -> str:
    """'No Recovery' -> 'no_recovery' (the variant's suffix)."""
    return row.lower().replace(" ", "_")


# (ablation, its override or None, Table 3's row)
ABLATIONS = [(FULL, None, FULL_ROW)] + [(slug(row), o, row) for row, o in paper_numbers.TABLE3_OVERRIDES.items()]
SWITCHES = [_override_key(o) for _, o, _ in ABLATIONS if o]  # policy.recovery, policy.recenter, policy.shrink


def variants(policy: str) -> list[Variant]:
    return [
        Variant(
            policy if o is None else f"{policy}-{name}",
            policy,
            () if o is None else (o,),
            info={"ablation": name, "paper_row": row},
        )
        for name, o, row in ABLATIONS
    ]


def ablation_settings(
    policy: str,
    trials: int,
    max_actions: int,
    seed: int,
    threshold_px: int | None,
    overrides: list[str],
    split: str = "test",
    allow_overlap: bool = False,
) -> Settings:
    """The ablation evaluation of `policy`; UsageError naming a bad value."""

    known = policy_names()
    if policy not in known:
        raise UsageError(
            f"--policy={policy!r}: not a policy; "
            "expected one with recovery, recentering and shrinking (lp0ap1, aep, ...)"
        )
    if getattr(policy_class(policy_target(policy)), "task", "flatten") != "flatten":
        raise UsageError(
            f"--policy={policy}: a folding policy; "
            "ablations switch off a flattening policy's recovery, recentering and shrinking"
        )
    base = OmegaConf.to_container(compose([f"policy={policy}"]).policy, resolve=False)
    lacking = [k.split(".", 1)[1] for k in SWITCHES if k.split(".", 1)[1] not in base]
    if lacking:
        raise UsageError(
            f"--policy={policy}: has no {', '.join(repr(k) for k in lacking)} parameter; ablations switch off "
            "recovery, recentering and shrinking (e.g. lp0ap1, aep)"
        )
    for o in overrides:
        if _override_key(o) in SWITCHES:
            raise UsageError(f"{o}: ablations set {_override_key(o)} themselves (one variant each); leave it out")
    settings = parse_settings(
        variants(policy),
        trials,
        max_actions,
        seed,
        threshold_px,
        overrides,
        "flatten",
        "ablations",
        split,
        allow_overlap,
    )
    settings.label = policy
    settings.extra = {"ablations": {"policy": policy, "reference": policy}}
    return settings


# ---- Table 3 ---------------------------------------------------------------------------------


def paired(rows: list[dict], name: str, reference: str, key: str, scale: float = 1.0) -> str:
    """Mean ± sd of the per-trial differences `name - reference` over the trials both have, '(n=...)' pairs."""
    return pm(summary_paired(rows, name, reference, key, scale), sign=True, pairs=True)


def format_ablation_table(run: dict, rows: list[dict]) -> str:
    proto = run["protocol"]
    rule = StopRule.from_dict(proto["threshold"])
    trials = int(proto["trials"])
    info = run.get("ablations", {})
    policy, ref = info.get("policy", "?"), info.get("reference", info.get("policy"))
    L = [
        "# Ablations (the paper's Table 3)",
        "",
        f"Ours: `{policy}` on the MuJoCo simulated cell, in full and with one of recovery, recentering and shrinking "
        f"switched off, {trials} trials per variant from the same seeded crumples "
        f"(trial i: {stream_text(proto.get('split', UNRECORDED), proto['seed'])}), "
        f"at most {proto['max_actions']} actions, stopping at {rule.describe()}. "
        "Paper: LP0AP1 on the real Google Reach cell, "
        "10 trials, at most 100 actions, C = 45,000 px.",
        "",
        "| Algorithm | Ours | Override | Trials | % Coverage (max) | paper | Actions | paper | Reached C "
        "| Actions to C (reached) "
        "| Δ Actions vs full (paired) | Δ % Coverage vs full (paired) "
        "| Time/Act (s, sim) | paper (s, real) | Wall/Act (s) | Dataset (paper) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name in run["policies"]:
        alg = run["algorithms"][name]
        variant = alg.get("variant") or {}
        row_name = variant.get("paper_row")
        p = paper_numbers.TABLE3.get(row_name) if row_name else None
        shown = (policy.upper() if row_name == FULL_ROW else row_name) if row_name else "—"
        mine = [r for r in rows if r["algorithm"] == name]
        acted = [r for r in mine if r["actions"] > 0]
        walls = [r for r in acted if r["wall_seconds"] is not None]
        own = variant.get("overrides", [])
        is_ref = name == ref
        L.append(
            "| "
            + " | ".join(
                [
                    shown,
                    f"`{name}`" + checkpoint_mark(alg),
                    " ".join(own) if own else "none (full)",
                    f"{len(mine)}/{trials}",
                    mean_sd([r["max_coverage"] for r in mine], 100),
                    paper_pm(p.coverage) if p else "—",
                    mean_sd([r["actions"] for r in mine]),
                    paper_pm(p.actions) if p else "—",
                    f"{sum(r['reached'] for r in mine)}/{len(mine)}" if mine else "—",
                    mean_sd([r["actions_to_threshold"] for r in mine if r["reached"]]),
                    "reference" if is_ref else paired(rows, name, ref, "actions"),
                    "reference" if is_ref else paired(rows, name, ref, "max_coverage", 100),
                    mean_sd([r["sim_seconds"] / r["actions"] for r in acted]),
                    paper_pm(p.time_per_action) if p else "—",
                    mean_sd([r["wall_seconds"] / r["actions"] for r in walls], digits=2),
                    str(p.dataset) if p and p.dataset is not None else "—",
                ]
            )
            + " |"
        )
    L += [
        "",
        "Mean ± standard deviation (population) over the trials. % Coverage is the maximum coverage of a trial as a "
        "percentage of the flat shirt's mask; Actions counts the actions executed "
        "(the maximum when C was never reached, "
        "as the paper counts them). Δ columns: the mean ± sd of the per-trial differences (variant − full) "
        "over the trials "
        "both have; trial i of every variant starts from the same crumple, so the differences are paired. "
        "Time/Act is the "
        "simulated cell's clock per action (the paper's is the real robot's); Wall/Act is this machine's.",
    ]
    if policy != "lp0ap1":
        L += ["", f"The paper ablates LP0AP1; its figures are shown beside our `{policy}` rows for reference only."]
    common = [o for o in run.get("overrides", []) if not o.lstrip("+~").startswith("policy.")]
    L += ["", f"Overrides (cell, primitives): {' '.join(common) if common else 'none'}. {OUTPUTS_NOTE}"]
    return "\n".join(L) + "\n"
