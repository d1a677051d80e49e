"""The flattening protocol's stop rule: the coverage threshold C, the same for every algorithm.

Two rules: `fraction` (the default), coverage >= 96 % of this cell's flat shirt (exactly
`Observation.flat`); and `px`, coverage_px >= N mask pixels (the paper's code: 45,000 of its
47,000 px flat shirt). The rule is applied to each observation, policy-independently, by
`TrialPolicy`, which stands in for the policy's own `done` in the episode loop; and again to
the logged coverage of every observation when results are rebuilt, so both agree by construction
(the logged `coverage_after` / `coverage_after_px` are the very values the live check saw).
"""

from __future__ import annotations

from dataclasses import dataclass

from collect.cell.perception import FLAT_THRESHOLD

RULES = ("fraction", "px", "policy")  # policy: the policy's own goal (a folding policy's last fold)


@dataclass(frozen=True)
class StopRule:
    rule: str = "fraction"  # RULES
    value: float = FLAT_THRESHOLD  # fraction of the flat shirt, or mask pixels

    def __post_init__(self):
        if self.rule not in RULES:
            raise ValueError(f"threshold rule {self.rule!r}: expected one of {list(RULES)}")
        if not self.value > 0:
            raise ValueError(f"threshold {self.value!r}: expected a positive value")

    def reached(self, coverage: float, coverage_px: int) -> bool:
        if self.rule == "policy":
            raise ValueError("the 'policy' stop rule is the policy's own done(); it has no coverage threshold")
        if self.rule == "px":
            return int(coverage_px) >= self.value
        return float(coverage) >= self.value

    @property
    def label(self) -> str:
        """As results.csv's `threshold` column writes it."""
        if self.rule == "policy":
            return "policy"
        return f"coverage_px>={int(self.value)}" if self.rule == "px" else f"coverage>={self.value:g}"

    def describe(self) -> str:
        if self.rule == "policy":
            return "the policy's own end (a folding policy's last fold)"
        if self.rule == "px":
            return f"coverage >= {int(self.value):,} mask pixels (the paper's code's rule)"
        return f"coverage >= {self.value:.0%} of the flat shirt (the paper's C)"

    def to_dict(self) -> dict:
        return {"rule": self.rule, "value": int(self.value) if self.rule == "px" else float(self.value)}

    @classmethod
    def from_dict(cls, d: dict) -> StopRule:
        return cls(str(d["rule"]), float(d["value"]))


class TrialPolicy:
    """The policy as a trial runs it: its `done` is the stop rule (the policy's own for the
    `policy` rule) and its episodes start from the trial's start state; everything else is the
    wrapped policy's."""

    def __init__(self, policy, rule: StopRule, start: str | None = None):
        self._policy = policy
        self.rule = rule
        self.start = start or policy.start

    def __getattr__(self, name):
        if name == "_policy":  # not yet set (e.g. while copying): no recursion
            raise AttributeError(name)
        return getattr(self._policy, name)

    def done(self, obs) -> bool:
        if self.rule.rule == "policy":
            return self._policy.done(obs)
        return self.rule.reached(obs.coverage, obs.coverage_px)
