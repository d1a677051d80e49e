"""The paper's own flattening numbers, printed beside ours in `table.md`.

Hoque et al., "Learning to Fold Real Garments with One Arm", measured on the real Google Reach cell:
10 trials per algorithm from a crumpled shirt, at most 100 actions, stopping at the coverage
threshold C (45,000 of the flat shirt's 47,000 mask pixels, 96 %).
Values are copied from the LaTeX source as printed (mean, standard deviation).
"""

from __future__ import annotations

from dataclasses import dataclass

# Section "Flattening Metrics": the protocol, and the start state it produces.
TRIALS = 10
MAX_ACTIONS = 100
FLAT_PX = 47_000  # the flat shirt's mask on the paper's cell
THRESHOLD_PX = 45_000  # C in pixels (the paper's code's rule: coverage_px >= 45000)
THRESHOLD_FRACTION = 0.96  # C as a fraction of the flat shirt
START_COVERAGE = (37.5, 14.9)  # % after the 6-action crumple, mean and std "over 45 trials"
START_COVERAGE_TRIALS = 45


@dataclass(frozen=True)
class PaperRow:
    coverage: tuple[float, float]  # "% Coverage": the maximum coverage, % of the flat shirt
    actions: tuple[float, float]  # "Actions": actions executed (100 when C was never reached)
    dataset: int | None  # "Dataset": training samples (None: N/A, not learned)
    time_per_action: tuple[float, float]  # "Time/Act (s)" on the real robot


# Table 1 (tab:flatten), "Flattening results ... averages and standard deviations are computed over 10 trials".
TABLE1: dict[str, PaperRow] = {
    "RAND": PaperRow((55.0, 6.0), (100.0, 0.0), None, (23.9, 2.5)),
    "HUMAN": PaperRow((97.7, 3.9), (11.9, 5.3), None, (45.1, 18.6)),
    "AEP": PaperRow((55.3, 5.5), (100.0, 0.0), None, (24.6, 2.0)),
    "IDYN": PaperRow((57.0, 5.9), (100.0, 0.0), 3936, (23.7, 3.7)),
    "KP": PaperRow((72.4, 9.2), (100.0, 0.0), 681, (25.7, 2.7)),
    "CRL": PaperRow((73.8, 8.4), (100.0, 0.0), 3936, (32.1, 5.3)),
    "DROP": PaperRow((97.7, 1.3), (38.6, 20.6), 524, (25.7, 0.8)),
    "LP0AP1": PaperRow((97.7, 1.4), (31.9, 17.2), 524, (25.6, 0.9)),
}

# Table 3 (tab:ablations, appendix "Ablation Studies"): LP0AP1 without one of its additions, 10 trials.
TABLE3: dict[str, PaperRow] = {
    "LP0AP1": PaperRow((97.7, 1.4), (31.9, 17.2), 524, (25.6, 0.9)),
    "No Recovery": PaperRow((96.0, 7.3), (53.5, 30.3), 524, (25.5, 1.2)),
    "No Recentering": PaperRow((96.4, 1.0), (65.6, 27.2), 524, (25.6, 1.2)),
    "No Shrinking": PaperRow((94.8, 6.6), (61.2, 28.9), 524, (25.5, 0.8)),
}
# The override of ours that each Table 3 row corresponds to (for an ablation evaluation).
TABLE3_OVERRIDES = {
    "No Recovery": "policy.recovery=false",
    "No Recentering": "policy.recenter=false",
    "No Shrinking": "policy.shrink=false",
}

# Our policy (conf/policy/<name>.yaml) -> its Table 1 row.
PAPER_ROW = {
    "rand": "RAND",
    "aep": "AEP",
    "oracle": "HUMAN",
    "idyn": "IDYN",
    "kp": "KP",
    "crl": "CRL",
    "drop": "DROP",
    "lp0ap1": "LP0AP1",
    # a diagnostic row: not in TABLE1, so no paper number beside it
    "oracle_aep": "teacher ceiling: ORACLE pick, AEP place",
}

# Where ours is not the paper's algorithm itself.
NOTES = {
    "oracle": "stands in for HUMAN (teleoperation): a sim-only supervisor on the privileged cloth state",
    "oracle_aep": (
        "a diagnostic, not a row of the paper (no paper number): the best LP0AP1 can do with a perfect pick predictor"
    ),
}


@dataclass(frozen=True)
class FoldRow:
    iou: tuple[float, float] | None  # "IoU": of the final mask and the goal after the best rigid transform
    wrinkle: tuple[float, float] | None  # "Wrinkle": Canny edge pixels / interior pixels
    actions: tuple[float, float] | None
    time_per_action: tuple[float, float] | None  # "Time/Act (s)" on the real robot


# Table 2 (tab:fold), "Folding results ... averages and standard deviations are computed over 5 trials".
FOLD_TRIALS = 5
TABLE2: dict[str, FoldRow] = {
    "GOAL": FoldRow((0.98, 0.0), (0.093, 0.0), None, None),
    "HUMAN": FoldRow((0.74, 0.06), (0.088, 0.023), (4.4, 0.5), (63.8, 14.9)),
    "ASM": FoldRow((0.69, 0.08), (0.087, 0.038), (4.0, 0.0), (35.1, 1.9)),
    "LP0LP1": FoldRow((0.68, 0.08), (0.112, 0.032), (4.0, 0.0), (35.7, 1.3)),
    "A-ASM": FoldRow((0.62, 0.12), (0.112, 0.038), (4.0, 0.0), (35.5, 1.7)),
}
FOLD_ROW = {"fold_oracle": "HUMAN", "asm": "ASM", "lp0lp1": "LP0LP1", "a_asm": "A-ASM"}
FOLD_NOTES = {
    "fold_oracle": "stands in for HUMAN (teleoperation): the sim's fold demonstrator on the privileged cloth state"
}


def row_for(policy: str) -> tuple[str | None, PaperRow | None]:
    """The Table 1 row name and values for one of our policies (None, None if the paper has none)."""
    name = PAPER_ROW.get(policy)
    return name, (TABLE1.get(name) if name else None)
