"""The cell interface and the one rollout, driven through a conforming fake cell (no MuJoCo)."""

import json
from pathlib import Path

import numpy as np
import pytest
from fake_cell import FakeCell
from omegaconf import OmegaConf

from collect.cell import Cell, PrivilegedCell, SimulationUnstable, primitives
from collect.compose import compose, policy_names
from collect.paths import conf_dir
from collect.policies import Action, Policy
from collect.policies.baselines import EdgePullPolicy, RandomPolicy
from collect.recording.collector import collect
from collect.recording.log import read_episode
from collect.recording.rollout import Episode, rollout
from collect.recording.run_dir import RunSpec

ROOT = Path(__file__).resolve().parents[2]


def test_the_fake_cell_is_a_cell_and_not_a_privileged_one():
    with FakeCell() as cell:
        assert isinstance(cell, Cell) and not isinstance(cell, PrivilegedCell)
        assert cell.observe().flat
    assert cell.closed


def test_primitives_run_on_the_fake_cell_through_the_interface_alone():
    cell = FakeCell()
    obs = cell.observe()
    pick = np.array([obs.camera.project([0.1, 0.0, 0.0])[0], obs.camera.project([0.1, 0.0, 0.0])[1]])
    result = primitives.pick_and_place(cell, obs, pick, pick + [30, 0])
    assert result.grasped > 0 and "close_gripper" in cell.calls and "open_gripper" in cell.calls
    cell.reset("crumpled", np.random.default_rng(0), {"crumple_drops": 3})
    assert cell.observe().coverage < 0.98 and cell.calls.count("close_gripper") == 1 + 3


def test_rollout_ends_at_the_goal_and_the_hooks_see_every_transition():
    cell = FakeCell()
    seen = []
    r = rollout(
        cell,
        EdgePullPolicy.for_cell(cell),
        np.random.default_rng(1),
        max_actions=5,
        on_step=seen.append,
        start="crumpled",
    )
    assert r.transitions == len(seen) == len(r.coverage) - 1 <= 5
    assert [t.index for t in seen] == list(range(len(seen)))
    assert all(t.record()["coverage_after"] == pytest.approx(c) for t, c in zip(seen, r.coverage[1:]))
    flat = rollout(cell, EdgePullPolicy.for_cell(cell), np.random.default_rng(1), max_actions=5, start="flat")
    assert flat.ended == "goal" and flat.transitions == 0


class UnstableOnSecondAction(FakeCell):
    def __init__(self):
        super().__init__()
        self.moves = 0

    def lay_flat(self, pose=None):
        super().lay_flat(pose)
        self.moves = 0

    def open_gripper(self):
        self.moves += 1
        if self.moves == 2:
            self.lay_flat()
            raise SimulationUnstable("simulation unstable at t=1.000 s: test; the cell was reset to the flat shirt")
        super().open_gripper()


def test_an_unstable_simulation_ends_the_episode_once_and_its_transition_is_never_returned():
    cell = UnstableOnSecondAction()
    seen = []
    r = rollout(
        cell,
        RandomPolicy.for_cell(cell),
        np.random.default_rng(0),
        max_actions=10,
        start="flat",
        stop_at_goal=False,
        on_step=seen.append,
    )
    assert r.ended.startswith("unstable: simulation unstable") and r.transitions == len(seen) == 1
    ep = Episode(cell, np.random.default_rng(0))
    ep.start("flat")
    assert ep.step(Action("flatten", *_pull(ep.observation))) is not None
    assert ep.step(Action("flatten", *_pull(ep.observation))) is None and ep.ended.startswith("unstable")
    with pytest.raises(RuntimeError, match="has ended"):
        ep.step(Action("drop"))


def _pull(obs):
    p = np.argwhere(obs.mask)[len(np.argwhere(obs.mask)) // 2][::-1].astype(float)
    return p, p + [20, 0]


def test_a_collection_runs_end_to_end_on_the_fake_cell_in_worker_processes(tmp_path):
    spec = RunSpec(
        policy={"_target_": "collect.policies.baselines.EdgePullPolicy.for_cell"},
        cell={"_target_": "fake_cell.FakeCell"},
        primitives={"crumple_drops": 2},
        n=7,
        seed=3,
        episode_length=3,
        stop_at_flat=False,
    )
    figures = collect(spec, tmp_path / "run", workers=2)
    assert figures["transitions"] == 7 and figures["episodes"] == 3
    eps = [read_episode(p) for p in sorted((tmp_path / "run" / "episodes").glob("*.mcap"))]
    assert [len(e.steps) for e in eps] == [3, 3, 1]
    meta = eps[0].config
    assert meta["cell"]["_target_"] == "fake_cell.FakeCell" and meta["policy_params"]["name"] == "aep"
    assert meta["perception"]["flat_px"] == FakeCell().perception.flat_px
    assert eps[0].steps[0].observation.sim is None  # a real cell's log: no privileged state
    again = collect(spec, tmp_path / "again", workers=1)
    assert again["transitions"] == 7
    same = [
        p.read_bytes() == q.read_bytes()
        for p, q in zip(
            sorted((tmp_path / "run" / "episodes").glob("*.mcap")),
            sorted((tmp_path / "again" / "episodes").glob("*.mcap")),
        )
    ]
    assert all(same) and len(same) == 3  # bit for bit, whatever the worker count


def test_policy_yaml_names_the_class_and_restates_no_default():
    for name in policy_names():
        raw = OmegaConf.to_container(OmegaConf.load(conf_dir() / "policy" / f"{name}.yaml"))
        assert set(raw) == {"defaults", "_target_"}, (name, raw)
        cfg = OmegaConf.to_container(compose([f"policy={name}"]).policy)
        assert cfg["_target_"] == raw["_target_"] and len(cfg) > 1 or name == "com_drop"


def test_policy_params_come_from_one_dataclass_and_overrides_are_typed():
    cfg = OmegaConf.to_container(compose(["policy=aep", "policy.recovery=false", "policy.k_far=30"]).policy)
    cell = FakeCell()
    policy = EdgePullPolicy.for_cell(cell, **{k: v for k, v in cfg.items() if k != "_target_"})
    assert policy.params.recovery is False and policy.params.k_far == 30.0 and policy.params.k_near == 14.0
    assert json.loads(json.dumps(policy.config()))["k_far"] == 30.0
    assert isinstance(policy, Policy)


def test_a_run_directory_and_a_logged_cell_of_the_old_module_layout_read_as_todays(tmp_path):
    """Runs and logs written before the modules moved into subpackages name the old `_target_`s."""
    from collect.compose import DEFAULT_CELL_TARGET, logged_cell_config

    spec = RunSpec(
        policy={"_target_": "collect.policies.baselines.EdgePullPolicy.for_cell"},
        cell={"_target_": "fake_cell.FakeCell"},
        primitives={"crumple_drops": 2},
        n=3, seed=3, episode_length=3, stop_at_flat=False,
    )  # fmt: skip
    out = tmp_path / "run"
    collect(spec, out, workers=1)
    run_file = out / "run.json"
    old = json.loads(run_file.read_text())
    old["policy"]["_target_"] = "collect.policies.EdgePullPolicy.for_cell"  # where the class lived before
    run_file.write_text(json.dumps(old))
    before = {p.name: p.read_bytes() for p in (out / "episodes").iterdir()}
    assert collect(spec, out, workers=1)["new_transitions"] == 0  # the same run: resumed, nothing redone
    assert {p.name: p.read_bytes() for p in (out / "episodes").iterdir()} == before
    cell = logged_cell_config({"_target_": "collect.sim.SimCell", "garment": {"color": "red"}})
    assert cell["_target_"] == DEFAULT_CELL_TARGET == "collect.cell.sim.SimCell"
