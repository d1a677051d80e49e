"""What an evaluation is: its algorithms' composed configs, the protocol, and its identity on disk.

Every policy's config is composed as `python -m collect` composes it (`compose(["policy=<name>",
*overrides])`), with three evaluation rules: `ckpt.<name>=PATH` sets that policy's checkpoint; a
`policy.<key>=value` override applies to each listed policy that has the key (and must fit at
least one); every other override (cell, primitives) applies to all. Bad input raises `UsageError`
(exit 2) with one line naming the option and what was expected.

An algorithm (a row of the tables, a log directory) is a *variant*: a policy under a name, with its
own overrides after the common ones and optionally its own checkpoint. `flatten`/`fold` make one
plain variant per listed policy (named as the policy); `ablations` (evaluate/experiments/ablations.py) makes
the policy and its ablated versions (`lp0ap1-no_recovery`: `policy.recovery=false`), `sweep`
(evaluate/experiments/sweep.py) one per checkpoint of a training sweep (`lp0ap1-<job>`).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from collect.cell.config import ConfigError
from collect.compose import compose, hydra_error_line, policy_class, policy_names, policy_target
from collect.recording.run_dir import RunSpec
from collect.recording.sharding import hydra_message
from collect.recording.splits import UNRECORDED, SplitError, check_split
from evaluate.running.protocol import StopRule

TASKS = ("flatten", "fold")  # the trials' task: the paper's Table 1 (and 3) and Table 2
# run.json's "evaluation": the command that made DIR (ablations and sweep run flattening trials).
EVALUATIONS = {"flatten": "flatten", "fold": "fold", "ablations": "flatten", "sweep": "flatten"}
FOLD_START = "flat_pose"  # folding trials start flat at a seeded random rigid pose (A-ASM: crumpled)
LOGS_DIR = "logs"
# Far beyond any evaluation (the paper: 10 trials of at most 100 actions): a larger value is a typo
# that would otherwise run for years.
MAX_TRIALS = 100_000
MAX_ACTIONS = 10_000


class EvaluationError(RuntimeError):
    """An evaluation that cannot start or continue; the message says why and what to do."""

    exit_code = 1


class UsageError(EvaluationError):
    """Bad input on the command line (or an --out of another evaluation)."""

    exit_code = 2


@dataclass(frozen=True)
class Variant:
    """What the command line asks for one algorithm: a policy under a name, with its own overrides."""

    name: str  # the algorithm's (and its log directory's) name
    policy: str  # conf/policy/<policy>.yaml
    overrides: tuple[str, ...] = ()  # its own Hydra overrides (policy.<key>=value), applied after the common ones
    ckpt: str | None = None  # its own checkpoint (a sweep's job), instead of ckpt.<policy>=PATH
    info: dict = field(
        default_factory=dict, compare=False
    )  # recorded in run.json (an ablation's name, a job's overrides)


@dataclass(frozen=True)
class Algorithm:
    name: str  # the variant's name (the policy's for flatten/fold), also the log directory's
    policy: dict  # its composed Hydra config, resolved (checkpoint included)
    overrides: tuple[str, ...]  # the Hydra overrides it was composed with
    start: str = "crumpled"  # its trials' start state (collect.cell.START_STATES)
    variant: dict | None = None  # a variant's {"of": policy, "overrides": its own, ...info}; None: the policy itself
    checkpoint: dict | None = (
        None  # a learned policy's checkpoint: its hashes, the splits it was trained on, whether they overlap
    )

    @property
    def policy_name(self) -> str:
        """conf/policy/<policy_name>.yaml"""
        return self.variant["of"] if self.variant else self.name

    def to_dict(self) -> dict:
        d = {
            "policy": self.policy,
            "overrides": list(self.overrides),
            "logs": f"{LOGS_DIR}/{self.name}",
            "start": self.start,
        }
        if self.variant is not None:
            d["variant"] = self.variant
        if self.checkpoint is not None:
            d["checkpoint"] = self.checkpoint
        return d

    @classmethod
    def from_dict(cls, name: str, d: dict) -> Algorithm:
        return cls(
            name,
            d["policy"],
            tuple(d.get("overrides", [])),
            d.get("start", "crumpled"),
            d.get("variant"),
            d.get("checkpoint"),
        )


@dataclass
class Settings:
    algorithms: list[Algorithm]
    trials: int
    seed: int
    max_actions: int
    rule: StopRule
    cell: dict
    primitives: dict
    overrides: list[str] = field(default_factory=list)  # as given, ckpt.* excluded
    ckpts: dict[str, str] = field(default_factory=dict)
    task: str = "flatten"  # TASKS
    evaluation: str = ""  # EVALUATIONS ("": the task); run.json's "evaluation"
    label: str = ""  # the default directory's name part ("": the algorithms' names)
    extra: dict = field(default_factory=dict)  # more of run.json (e.g. "sweep": the training sweep)
    reference: str | None = (
        None  # --reference: the algorithm of the paired comparisons (None: as recorded, else the first)
    )
    split: str = "test"  # collect.recording.splits: the stream of the trials' start states

    @property
    def kind(self) -> str:
        return self.evaluation or self.task

    def protocol(self) -> dict:
        """What every algorithm of the evaluation shares; a directory holds one protocol."""
        return {
            "task": self.task,
            "trials": self.trials,
            "seed": self.seed,
            "split": self.split,
            "max_actions": self.max_actions,
            "threshold": self.rule.to_dict(),
            "cell": self.cell,
            "primitives": self.primitives,
        }

    def identity(self) -> dict:
        return {
            "evaluation": self.kind,
            "protocol": self.protocol(),
            "algorithms": {a.name: a.to_dict() for a in self.algorithms},
        }

    @classmethod
    def from_run(cls, run: dict) -> Settings:
        """The settings a DIR's run.json records (what a shard job runs from)."""
        proto = run["protocol"]
        task = proto.get("task", "flatten")  # run.json of evaluations before the fold task had none
        algorithms = [Algorithm.from_dict(n, run["algorithms"][n]) for n in run["policies"]]
        return cls(
            algorithms,
            int(proto["trials"]),
            int(proto["seed"]),
            int(proto["max_actions"]),
            StopRule.from_dict(proto["threshold"]),
            proto["cell"],
            proto["primitives"],
            list(run.get("overrides", [])),
            dict(run.get("ckpt", {})),
            task,
            run["evaluation"] if run["evaluation"] != task else "",
            split=proto.get("split", UNRECORDED),
        )

    def run_spec(self, alg: Algorithm) -> RunSpec:
        """The collection-stage run of one algorithm's trials: episode i is trial i (seeded from
        (split, seed, i)), at most max_actions long, ended early by the stop rule. `n`, the collector's
        transition count, is the most the trials can hold (trials x max_actions)."""
        return RunSpec(
            policy=alg.policy,
            cell=self.cell,
            primitives=self.primitives,
            n=self.trials * self.max_actions,
            seed=self.seed,
            episode_length=self.max_actions,
            stop_at_flat=True,
            split=self.split,
        )

    def default_out(self) -> Path:
        """runs/evaluate/<evaluation>-<policies>-<hash of the settings>: the same command resumes."""
        digest = hashlib.sha256(json.dumps(self.identity(), sort_keys=True).encode()).hexdigest()[:8]
        return (
            Path("runs")
            / "evaluate"
            / f"{self.kind}-{self.label or '+'.join(a.name for a in self.algorithms)}-{digest}"
        )


def _override_key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def parse_settings(
    policies: str | list[Variant],
    trials: int,
    max_actions: int,
    seed: int,
    threshold_px: int | None,
    overrides: list[str],
    task: str = "flatten",
    evaluation: str = "",
    split: str = "test",
    allow_overlap: bool = False,
) -> Settings:
    """Settings from the command line's values; raises UsageError naming the bad one. `policies`:
    `--policies a,b` (one plain algorithm per policy), or the variants an evaluation makes.
    A checkpoint trained on starts of `split` is refused unless `allow_overlap` (then its row is
    marked)."""

    try:
        check_split(split)
    except SplitError as err:
        raise UsageError(str(err)) from None
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise UsageError(
            f"--seed={seed}: expected a non-negative integer (trial i starts from the crumple of (split, seed, i))"
        )
    if not 0 < trials <= MAX_TRIALS:
        raise UsageError(
            f"--trials={trials}: expected a positive number of trials, at most {MAX_TRIALS:,} (the paper: 10)"
        )
    if not 0 < max_actions <= MAX_ACTIONS:
        raise UsageError(
            f"--max-actions={max_actions}: expected a positive number of actions, "
            f"at most {MAX_ACTIONS:,} (the paper: 100)"
        )
    if threshold_px is not None and threshold_px <= 0:
        raise UsageError(
            f"--threshold-px={threshold_px}: expected a positive number of mask pixels (the paper's code: 45000)"
        )
    plain = isinstance(policies, str)
    if plain:
        names = [p.strip() for p in policies.split(",")]
        if not policies.strip() or any(not n for n in names):
            raise UsageError(
                f"--policies={policies!r}: expected a comma-separated list of policies, e.g. rand,aep,oracle"
            )
        variants = [Variant(n, n) for n in names]
    else:
        variants = list(policies)
        names = list(dict.fromkeys(v.policy for v in variants))
        twice = sorted({v.name for v in variants if [w.name for w in variants].count(v.name) > 1})
        if twice:
            raise UsageError(f"{', '.join(twice)}: two algorithms of one name")
    known = policy_names()
    for n in names:
        if n not in known:
            raise UsageError(f"--policies: {n!r} is not a policy; expected some of {', '.join(known)}")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise UsageError(f"--policies: {', '.join(dupes)} listed twice; list each policy once")
    for n in names:
        kind = getattr(policy_class(policy_target(n)), "task", "flatten")
        if kind != task:
            what = {"fold": "a folding policy (evaluate fold)", "flatten": "a flattening policy (evaluate flatten)"}[
                kind
            ]
            raise UsageError(f"--policies: {n!r} is {what}; {task} evaluates {task}ing policies")

    ckpts: dict[str, str] = {}
    rest: list[str] = []
    for o in overrides:
        if "=" not in o or o.startswith("-"):
            raise UsageError(
                f"{o!r}: expected a Hydra override key=value (e.g. primitives.crumple_drops=2) or ckpt.<policy>=PATH"
            )
        key, value = o.split("=", 1)
        if key.startswith("ckpt."):
            name = key[len("ckpt.") :]
            if name not in names and name not in {v.name for v in variants}:
                raise UsageError(f"{o}: {name!r} is not among --policies ({', '.join(names)})")
            if not value:
                raise UsageError(f"{o}: expected ckpt.{name}=PATH, the checkpoint of a training run of its model")
            ckpts[name] = value
        elif _override_key(o) in ("policy", "seed"):
            raise UsageError(f"{o}: not an override here; choose policies with --policies and the seed with --seed")
        else:
            rest.append(o)

    common = [o for o in rest if not _override_key(o).startswith("policy.")]
    scoped = [o for o in rest if _override_key(o).startswith("policy.")]
    used: set[str] = set()
    algorithms: list[Algorithm] = []
    cell = primitives = None
    for v in variants:
        n = v.policy
        try:
            base = OmegaConf.to_container(compose([f"policy={n}"]).policy, resolve=True)
        except Exception as err:  # noqa: BLE001 - Hydra's own message names the problem
            raise UsageError(f"policy {n!r}: its config does not compose ({hydra_message(err)})") from None
        mine = [o for o in scoped if o.startswith("+") or _override_key(o).split(".")[1] in base]
        used.update(mine)
        own = list(v.overrides)
        for o in own:
            key = _override_key(o)
            if not key.startswith("policy.") or key.split(".")[1] not in base:
                raise UsageError(f"{v.name}: {o}: policy {n!r} has no parameter {key[len('policy.') :]!r}")
        try:
            cfg = compose([f"policy={n}", *common, *mine, *own])
        except Exception as err:  # noqa: BLE001
            raise UsageError(
                hydra_error_line(err, "the keys are those of conf/: cell.*, primitives.*, policy.*")
            ) from None
        unknown = sorted(set(cfg) - {"cell", "primitives", "policy", "seed"})
        if unknown:
            raise UsageError(
                f"+{unknown[0]}: unknown key(s) {unknown}; overrides set keys under cell., primitives. and policy. only"
            )
        policy_cfg = OmegaConf.to_container(cfg.policy, resolve=True)
        given = [(f"ckpt.{k}", ckpts[k]) for k in (v.name, n) if k in ckpts]
        ckpt_arg, ckpt = (
            (f"{v.name}: checkpoint", v.ckpt) if v.ckpt is not None else (given[0] if given else (None, None))
        )
        if ckpt is not None:
            if "ckpt" not in policy_cfg:
                raise UsageError(
                    f"{ckpt_arg}={ckpt}: policy {n!r} takes no checkpoint (ckpt.<name> is for learned policies)"
                )
            if not Path(ckpt).is_file():
                raise UsageError(f"{ckpt_arg}={ckpt}: no such checkpoint file")
            policy_cfg["ckpt"] = ckpt
        if policy_cfg.get("ckpt") == "???":
            raise UsageError(
                f"{n}: a learned policy needs its checkpoint: add ckpt.{n}=PATH (a training run's checkpoint)"
            )
        checkpoint = (
            checkpoint_record(ckpt_arg or f"ckpt.{n}", policy_cfg["ckpt"], split, allow_overlap)
            if policy_cfg.get("ckpt")
            else None
        )
        this_cell = OmegaConf.to_container(cfg.cell, resolve=True)
        this_prim = OmegaConf.to_container(cfg.primitives, resolve=True)
        if cell is None:
            cell, primitives = this_cell, this_prim
        elif (this_cell, this_prim) != (cell, primitives):  # only policy.* differ between algorithms
            raise UsageError(
                f"policy {n!r}: its config sets cell or primitives values the others do not; evaluate it on its own"
            )
        own_start = getattr(policy_class(policy_target(n)), "start", "crumpled")
        start = FOLD_START if task == "fold" and own_start != "crumpled" else "crumpled"
        variant = None if plain else {"of": n, "overrides": own, **v.info}
        algorithms.append(Algorithm(v.name, policy_cfg, tuple(common + mine + own), start, variant, checkpoint))
    unused = [o for o in scoped if o not in used]
    if unused:
        raise UsageError(
            f"{unused[0]}: none of the policies {', '.join(names)} "
            f"has the parameter {_override_key(unused[0])[len('policy.') :]!r}"
        )
    if task == "fold":
        from collect.policies.folding import check_foldable  # at call time: keeps the policies out of start-up

        family = (cell.get("garment") or {}).get("family") if isinstance(cell, dict) else None
        if family is not None:  # a simulated cell's garment (a real cell's is whatever lies on the mat)
            try:
                check_foldable(family, "evaluate fold")
            except ConfigError as err:
                raise UsageError(str(err)) from None
        if threshold_px is not None:
            raise UsageError(
                "--threshold-px: folding trials end with the policy's last fold, not at a coverage threshold"
            )
        rule = StopRule("policy", 1.0)
    else:
        rule = StopRule("px", float(threshold_px)) if threshold_px is not None else StopRule()
    return Settings(
        algorithms,
        trials,
        seed,
        max_actions,
        rule,
        cell,
        primitives,
        [o for o in overrides if not o.startswith("ckpt.")],
        ckpts,
        task,
        evaluation if evaluation != task else "",
        split=split,
    )


def checkpoint_mark(algorithm: dict) -> str:
    """What a table shows beside a learned row whose checkpoint overlaps the split, or whose
    provenance is unknown (run.json's `algorithms.<name>.checkpoint`)."""
    record = algorithm.get("checkpoint")
    if not record:
        return ""
    if record.get("overlap"):
        return f" (trained on {', '.join(record.get('splits') or [])}: overlap allowed)"
    return " (provenance unknown)" if record.get("provenance") == "unknown" else ""


def checkpoint_record(arg: str, ckpt: str, split: str, allow_overlap: bool) -> dict:
    """What run.json records of a checkpoint (its hashes and the splits its dataset was drawn from);
    one trained on `split` is refused unless `allow_overlap`."""
    from train.checkpoints import provenance  # at call time: keeps torch out of start-up
    from train.learned_policies import CheckpointError  # at call time: keeps pyarrow, torch out of start-up

    try:
        record = dict(provenance(ckpt))
    except CheckpointError as err:
        raise UsageError(str(err)) from None
    splits = record.get("splits")
    record["provenance"] = "unknown" if not splits or UNRECORDED in splits else "recorded"
    record["overlap"] = bool(splits) and split in splits
    if record["overlap"] and not allow_overlap:
        raise UsageError(
            f"{arg}={ckpt}: trained on the {split!r} split (its dataset holds starts of {', '.join(splits)}); "
            f"evaluating it on {split!r} would score it on starts it learned from: choose another --split, "
            "or pass --allow-overlap for a deliberate experiment (its rows are marked)"
        )
    return record


def differences(a, b, prefix: str = "") -> list[str]:
    """`key: X on disk vs Y now` for each leaf where two JSON-like dicts differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += differences(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix.rstrip('.')}: {a!r} on disk vs {b!r} now"]
