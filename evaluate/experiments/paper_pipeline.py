"""`python -m evaluate paper --profile smoke|cpu|paper`: the paper's experiments from nothing.

Stage by stage (each resumable: a finished stage's record in `DIR/stages/<name>.json` is reused,
and every stage is itself built from resumable parts — collection runs, dataset builds, training
runs, evaluations):

1. `rand`: the random dataset (RAND, episodes reset every `reset_every` actions);
2. `rand_data`: built into a dataset and labelled by the ORACLE (picks, visible keypoints);
3. `idyn`, `kp`, `crl`: each model trained on it;
4. `lp0ap1`: the LP0AP1 DAgger recipe (demonstrations, then rounds, training before each), and
   the pick FCN trained on its last version;
5. `lp0lp1`: fold demonstrations by the fold demonstrator, labelled with their own folds, the
   fold FCN trained on them;
6. `drop`: centre-of-mass drops collected, LP0AP1's pick-and-places from the recipe's rounds,
   DROP's threshold fitted by Q-iteration;
7. `pick_rule`: LP0AP1's pick rule chosen on `val` crumples (each rule of train.learned_policies.PICK_RULES
   with the last round's model, paired; most trials reaching C, then fewest actions, then highest
   coverage), then used by every LP0AP1-based row of the tables;
8. `flatten`, `ablations`, `fold`: the three evaluations (Tables 1, 3, 2), each one evaluation
   directory under `DIR/eval/` (`ablations`: `python -m evaluate ablations`' four paired variants);
9. `tables`: `DIR/paper.md`, the three tables with the wall time of every stage.

Splits (collect.recording.splits): every collection (RAND data, DAgger rollouts, drops, fold demonstrations)
draws its start states from `train`; the pick-rule choice from `val`; the three evaluations from
`--split` (default `test`), so no table row starts from a crumple any model learned from or any
choice was made on.

Profiles (conf/paper/<profile>.yaml) size every stage: `smoke` runs the whole chain in minutes
(the test of the pipeline), `cpu` is sized for a laptop CPU, `paper` has the paper's sizes.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

from omegaconf import OmegaConf

from collect.compose import compose
from collect.paths import conf_dir
from collect.policies.folding import FOLD_STEPS
from collect.recording.collector import collect
from collect.recording.files import write_atomic
from collect.recording.run_dir import RunSpec
from collect.recording.splits import SplitError, check_split
from evaluate.experiments.ablations import ablation_settings
from evaluate.experiments.drop import write_fit
from evaluate.experiments.sweep import best_job
from evaluate.reporting.results import collect_rows
from evaluate.running.run import run_evaluation
from evaluate.running.settings import UsageError, Variant, parse_settings

STAGES = (
    "rand",
    "rand_data",
    "idyn",
    "kp",
    "crl",
    "lp0ap1",
    "lp0lp1",
    "drop",
    "pick_rule",
    "flatten",
    "ablations",
    "fold",
    "tables",
)
PICK_RULE_POLICIES = ("lp0ap1", "drop", "a_asm")  # the rows that pick with LP0AP1's rule
PROFILES_DIR = "paper"


def load_profile(name: str) -> dict:
    path = conf_dir() / PROFILES_DIR / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in (conf_dir() / PROFILES_DIR).glob("*.yaml"))
        raise UsageError(f"--profile={name}: unknown; expected one of {', '.join(known)}")
    return OmegaConf.to_container(OmegaConf.load(path), resolve=True)


HEARTBEAT_S = 30.0


def _write_json(path: Path, record: dict) -> None:
    write_atomic(path, json.dumps(record, indent=1, default=str))


class Pipeline:
    def __init__(self, out: Path, profile: dict, workers: int, split: str = "test"):
        self.out, self.p, self.workers, self.split = Path(out), profile, workers, split
        self.stages_dir = self.out / "stages"
        self.common = list(profile.get("overrides", []))  # cell / primitives overrides of every run

    # ---- bookkeeping --------------------------------------------------------------------------
    def done(self, name: str) -> dict | None:
        f = self.stages_dir / f"{name}.json"
        return json.loads(f.read_text()) if f.is_file() else None

    def run(self, name: str, fn) -> dict:
        """Run stage `name` unless its record exists. Its wall time counts every attempt: a
        heartbeat (`stages/<name>.running.json`, every HEARTBEAT_S) keeps the time so far, so a
        stage killed and resumed later (a run split across days) reports its whole cost."""
        old = self.done(name)
        if old is not None:
            print(f"[{name}] kept ({old['seconds']:.0f} s when it ran)", flush=True)
            return old
        self.stages_dir.mkdir(parents=True, exist_ok=True)
        running = self.stages_dir / f"{name}.running.json"
        earlier = json.loads(running.read_text()) if running.is_file() else {"seconds": 0.0, "attempts": 0}
        attempts = int(earlier["attempts"]) + 1
        print(
            f"[{name}] ..." + (f" (attempt {attempts}, {earlier['seconds']:.0f} s before)" if attempts > 1 else ""),
            flush=True,
        )
        t = time.perf_counter()

        def so_far() -> dict:
            return {"seconds": float(earlier["seconds"]) + time.perf_counter() - t, "attempts": attempts}

        stop = threading.Event()

        def heartbeat() -> None:
            while not stop.wait(HEARTBEAT_S):
                _write_json(running, so_far())

        _write_json(running, so_far())
        beat = threading.Thread(target=heartbeat, daemon=True)
        beat.start()
        try:
            result = dict(fn())
        finally:
            stop.set()
            beat.join()
            _write_json(running, so_far())
        result.update(so_far())
        _write_json(self.stages_dir / f"{name}.json", result)
        running.unlink()
        print(f"[{name}] done in {result['seconds']:.0f} s", flush=True)
        return result

    def _collect(
        self,
        policy: str,
        n: int,
        reset_every: int,
        out: Path,
        extra: list[str] = (),
        stop_at_flat: bool = True,
        ckpt: str | None = None,
    ) -> None:
        cfg = compose([f"policy={policy}", *self.common, *extra])
        policy_cfg = OmegaConf.to_container(cfg.policy, resolve=True)
        if ckpt:
            policy_cfg["ckpt"] = ckpt
        spec = RunSpec(
            policy_cfg,
            OmegaConf.to_container(cfg.cell, resolve=True),
            OmegaConf.to_container(cfg.primitives, resolve=True),
            n,
            int(self.p.get("seed", 0)),
            reset_every,
            stop_at_flat,
            split="train",
        )
        collect(spec, out, workers=self.workers, label=policy)

    def train_overrides(self, experiment: str) -> list[str]:
        """The profile's training overrides of every model, then of this experiment's, then its weights file."""
        pretrained = self.p.get("pretrained")
        return [
            f"experiment={experiment}",
            *self.p["train_overrides"],
            *self.p.get("experiment_overrides", {}).get(experiment, []),
            *([f"model.net.pretrained={pretrained}"] if pretrained else []),
        ]

    def _train(self, dataset: Path, experiment: str) -> str:
        from train.run import train_round  # at call time: keeps hydra, lightning, pyarrow out of start-up

        return train_round(dataset, self.train_overrides(experiment), out_root=self.out / "train" / experiment)

    # ---- stages -------------------------------------------------------------------------------
    def rand(self) -> dict:
        r = self.p["rand"]
        self._collect("rand", int(r["n"]), int(r["reset_every"]), self.out / "runs" / "rand", stop_at_flat=False)
        return {"run": str(self.out / "runs" / "rand"), "transitions": int(r["n"])}

    def rand_data(self) -> dict:
        from datasets.build import build  # at call time: keeps pyarrow out of start-up
        from datasets.labels import label_with_oracle  # at call time: keeps pyarrow out of start-up

        data = self.out / "data" / "rand"
        b = build([self.out / "runs" / "rand"], data, ["python", "-m", "evaluate", "paper"])
        lab = label_with_oracle(data)
        return {"dataset": str(data), "transitions": b.get("transitions"), "labels": lab["labels"]}

    def model(self, experiment: str) -> dict:
        return {"ckpt": self._train(Path(self.done("rand_data")["dataset"]), experiment)}

    def lp0ap1(self) -> dict:
        from datasets.dagger import run_recipe  # at call time: keeps pyarrow out of start-up

        recipe = dict(self.p["dagger"])
        for part in [recipe["demonstrations"], *recipe["rounds"]]:
            part["overrides"] = [*self.common, *part.get("overrides", [])]
        out = self.out / "data" / "lp0ap1"
        rounds = run_recipe(
            recipe,
            out,
            runs=self.out / "runs" / "dagger",
            workers=self.workers,
            train_fn=lambda version: self._train(Path(version), "lp0ap1"),
        )
        last = Path(rounds[-1]["out"])
        return {
            "dataset": str(last),
            "ckpt": self._train(last, "lp0ap1"),
            "transitions": sum(int(r["transitions"]) for r in rounds),
        }

    def lp0lp1(self) -> dict:
        from datasets.build import build  # at call time: keeps pyarrow out of start-up
        from datasets.labels import label_with_actions  # at call time: keeps pyarrow out of start-up

        episodes = int(self.p["fold_demos"]["episodes"])
        run, data = self.out / "runs" / "fold_demos", self.out / "data" / "fold_demos"
        self._collect("fold_oracle", len(FOLD_STEPS) * episodes, len(FOLD_STEPS), run)
        build([run], data, ["python", "-m", "evaluate", "paper"])
        labels = label_with_actions(data, kind="fold")
        return {"dataset": str(data), "labels": labels["labels"], "ckpt": self._train(data, "lp0lp1")}

    def drop(self) -> dict:
        d = self.p["drops"]
        run = self.out / "runs" / "com_drop"
        self._collect("com_drop", int(d["n"]), int(d["reset_every"]), run, stop_at_flat=False)
        fit = write_fit(self.out / "drop", [run, self.out / "runs" / "dagger"], "lp0ap1")
        return {
            "threshold": fit["threshold"],
            "pnp_transitions": fit["pnp_transitions"],
            "drops": fit["drops"],
            "fit": str(self.out / "drop"),
        }

    def _ckpts(self) -> dict[str, str]:
        lp = self.done("lp0ap1")["ckpt"]
        return {
            "idyn": self.done("idyn")["ckpt"],
            "kp": self.done("kp")["ckpt"],
            "crl": self.done("crl")["ckpt"],
            "lp0ap1": lp,
            "drop": lp,
            "a_asm": lp,
            "lp0lp1": self.done("lp0lp1")["ckpt"],
        }

    def _evaluate(self, task: str, policies: list[str], part: dict, out: Path, extra: list[str] = ()) -> dict:
        ckpts = self._ckpts()
        overrides = [*self.common, *extra, *[f"ckpt.{n}={ckpts[n]}" for n in policies if n in ckpts]]
        settings = parse_settings(
            ",".join(policies),
            int(part["trials"]),
            int(part["max_actions"]),
            int(self.p.get("seed", 0)),
            None,
            overrides,
            task=task,
            split=self.split,
        )
        fig = run_evaluation(settings, out, self.workers, ["python", "-m", "evaluate", "paper"])
        return {"dir": str(out), "table": str(out / "table.md"), "trials": fig["rows"]}

    def pick_rule(self) -> dict:
        """LP0AP1's pick rule, chosen on `val` (never on the tables' split): each rule flattens the
        same `val` crumples with the last round's model (profile `pick_rule`: trials, max_actions;
        default the flattening table's), ranked as a training sweep's jobs (evaluate.experiments.sweep.best_job)."""
        from train.learned_policies import PICK_RULES  # at call time: keeps pyarrow, torch out of start-up

        part = self.p.get("pick_rule") or self.p["flatten"]
        out = self.out / "eval" / "pick_rule"
        variants = [
            Variant(f"lp0ap1-{rule}", "lp0ap1", (f"policy.pick_rule={rule}",), info={"pick_rule": rule})
            for rule in PICK_RULES
        ]
        overrides = [*self.common, f"ckpt.lp0ap1={self._ckpts()['lp0ap1']}"]
        settings = parse_settings(
            variants,
            int(part["trials"]),
            int(part["max_actions"]),
            int(self.p.get("seed", 0)),
            None,
            overrides,
            "flatten",
            "",
            "val",
        )
        run_evaluation(settings, out, self.workers, ["python", "-m", "evaluate", "paper"])
        run = json.loads((out / "run.json").read_text())
        rows = collect_rows(out, run).rows
        best = best_job(run, rows)
        scores = {
            rule: {
                "reached": sum(r["reached"] for r in rows if r["algorithm"] == f"lp0ap1-{rule}"),
                "trials": sum(1 for r in rows if r["algorithm"] == f"lp0ap1-{rule}"),
            }
            for rule in PICK_RULES
        }
        return {
            "rule": best[len("lp0ap1-") :],
            "split": "val",
            "dir": str(out),
            "table": str(out / "table.md"),
            "scores": scores,
        }

    def _pick_rule_override(self, policies) -> list[str]:
        return [f"policy.pick_rule={self.done('pick_rule')['rule']}"] if set(policies) & set(PICK_RULE_POLICIES) else []

    def flatten(self) -> dict:
        f = self.p["flatten"]
        drop_below = f"policy.drop_below={self.done('drop')['threshold']:g}"
        return self._evaluate(
            "flatten",
            list(f["policies"]),
            f,
            self.out / "eval" / "flatten",
            [drop_below, *self._pick_rule_override(f["policies"])],
        )

    def ablations(self) -> dict:
        """LP0AP1 in full and without each of its additions (Table 3): `python -m evaluate ablations`
        (evaluate.experiments.ablations) into one directory, the four variants on the same paired trials."""

        a = self.p["ablations"]
        out = self.out / "eval" / "ablations"
        overrides = [*self.common, f"ckpt.lp0ap1={self._ckpts()['lp0ap1']}", *self._pick_rule_override(["lp0ap1"])]
        settings = ablation_settings(
            "lp0ap1", int(a["trials"]), int(a["max_actions"]), int(self.p.get("seed", 0)), None, overrides, self.split
        )
        fig = run_evaluation(settings, out, self.workers, ["python", "-m", "evaluate", "paper"])
        return {"dir": str(out), "table": str(out / "table.md"), "trials": fig["rows"]}

    def fold(self) -> dict:
        f = self.p["fold"]
        return self._evaluate(
            "fold", list(f["policies"]), f, self.out / "eval" / "fold", self._pick_rule_override(f["policies"])
        )

    def tables(self) -> dict:
        parts = [
            "# The paper's experiments on the simulated cell",
            "",
            f"Profile `{self.p.get('name')}` ({self.p.get('description', '')}); seed {self.p.get('seed', 0)}; "
            f"data and models from the train split, tables on the {self.split} split; "
            f"overrides: {' '.join(self.common) or 'none'}.",
            "",
        ]
        rule = self.done("pick_rule")
        tried = ", ".join(f"`{r}` {v['reached']}/{v['trials']} reached C" for r, v in rule["scores"].items())
        parts += [
            f"LP0AP1's pick rule, chosen on the val split ({tried}; {rule['table']}): `{rule['rule']}`, "
            "used by every LP0AP1-based row.",
            "",
        ]
        for stage in ("flatten", "ablations", "fold"):
            parts += [Path(self.done(stage)["table"]).read_text(), ""]
        parts += ["## Wall time per stage", "", "| stage | seconds | attempts |", "| --- | --- | --- |"]
        parts += [f"| {s} | {self.done(s)['seconds']:.0f} | {self.done(s).get('attempts', 1)} |" for s in STAGES[:-1]]
        (self.out / "paper.md").write_text("\n".join(parts) + "\n")
        return {"paper": str(self.out / "paper.md")}

    def all(self) -> dict:
        steps = {
            "rand": self.rand,
            "rand_data": self.rand_data,
            "idyn": lambda: self.model("idyn"),
            "kp": lambda: self.model("kp"),
            "crl": lambda: self.model("crl"),
            "lp0ap1": self.lp0ap1,
            "lp0lp1": self.lp0lp1,
            "drop": self.drop,
            "pick_rule": self.pick_rule,
            "flatten": self.flatten,
            "ablations": self.ablations,
            "fold": self.fold,
            "tables": self.tables,
        }
        for name in STAGES:
            self.run(name, steps[name])
        return {"paper": self.out / "paper.md", "stages": {s: self.done(s)["seconds"] for s in STAGES}}


def run_paper(out: Path, profile_name: str, workers: int, split: str = "test") -> dict:
    try:
        check_split(split)
    except SplitError as err:
        raise UsageError(str(err)) from None
    profile = load_profile(profile_name)
    profile.setdefault("name", profile_name)
    profile["tables_split"] = split  # recorded in profile.json: one directory, one split
    pretrained = profile.get("pretrained")
    if pretrained and not Path(pretrained).is_file():
        raise UsageError(
            f"profile {profile_name}: pretrained={pretrained}: no such weights file; "
            "weights load from a local file only "
            "(torchvision's ResNet34_Weights.IMAGENET1K_V1, resnet34-b627a593.pth, "
            "fetched on a machine that can download)"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    marker = out / "profile.json"
    if marker.is_file() and json.loads(marker.read_text()) != profile:
        raise UsageError(
            f"--out={out}: holds a run of another profile (its profile.json differs); choose another --out"
        )
    marker.write_text(json.dumps(profile, indent=1))
    return Pipeline(out, profile, workers, split).all()
