"""HUMAN: a person at a browser page chooses every pick and place (collect/interfaces/web.py's teleoperation).

The policy runs where every policy runs (a collection or evaluation worker, inside the one rollout),
so its actions are logged like any other's. On its first episode it starts the web server in that
process and prints the URL; each observation is shown there with its coverage and the action
count, and the policy waits for the person's confirmed pick and place. Between actions the person
may also end the episode (the next starts from the policy's own start state) or reset it to a
crumpled or a flat start: the rollout asks the policy whether it is done before each action, so
that is where the policy waits. Where nothing asks (--no-stop-at-flat, an evaluation's stop rule),
it waits in `act` and an episode ends after its actions.

One person, one page: `python -m collect human` collects with one worker. The rollout does not tell
a policy its action budget, so after an episode's last action (its --reset-every, or the run's
--n) the page still waits: end the episode there (an action chosen then is not run, and the page
says so).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from collect.cell import START_STATES, Observation
from collect.cell.config import ConfigError, param
from collect.interfaces.web import Server, TeleopSession, WebError
from collect.policies import Action, Policy

PRIMITIVES = ("flatten", "fold")
DEFAULT_START = {"flatten": "crumpled", "fold": "flat"}


@dataclass(frozen=True)
class HumanParams:
    primitive: str = param("flatten", doc="what each confirmed pick and place runs: flatten or fold")
    start: str = param(
        "auto",
        doc="each episode's start state unless the person resets to another: crumpled, flat, flat_pose, "
        "or auto (crumpled for flatten, flat for fold)",
    )
    host: str = param("127.0.0.1", doc="the address the page listens on; any but loopback needs the printed token")
    port: int = param(8000, 0, 65535, doc="the page's port (0: a free one)")
    end_at_flat: bool = param(
        True, doc="flatten: end the episode when an action of the person's reaches coverage C (96 %)"
    )


class HumanPolicy(Policy):
    """HUMAN: the person's pick and place from the browser page (see the module's text)."""

    name = "human"
    Params = HumanParams
    interactive = True  # one person at one page: collect runs it with one worker

    def __init__(self, params=None, **kwargs):
        super().__init__(params, **kwargs)
        p = self.params
        if p.primitive not in PRIMITIVES:
            raise ConfigError(f"policy.primitive={p.primitive!r}: expected one of {list(PRIMITIVES)}")
        if p.start != "auto" and p.start not in START_STATES:
            raise ConfigError(f"policy.start={p.start!r}: expected auto or one of {list(START_STATES)}")
        if not p.host:
            raise ConfigError("policy.host='': expected an address to listen on, e.g. 127.0.0.1 or 0.0.0.0")
        self.task = "fold" if p.primitive == "fold" else "flatten"
        self.default_start = DEFAULT_START[p.primitive] if p.start == "auto" else p.start
        self.start = self.default_start  # the next episode's; the person may reset to another
        self.session = None
        self.server = None
        self._pending = None  # the person's action, chosen while `done` waited
        self._acted = 0  # actions run in this episode

    def _serve(self) -> None:
        from collect.recording.run_dir import CollectError  # at call time: keeps mcap out of start-up

        session = TeleopSession(self.params.primitive)
        try:
            self.server = Server(
                session, self.params.host, self.params.port, flags=("policy.host", "policy.port")
            ).start()
        except WebError as err:
            raise CollectError(f"human: {err}") from None
        self.session = session
        print(
            f"human: open {self.server.url} : the cell's overhead image; click the pick, then the place (or drag), "
            "Enter runs it",
            flush=True,
        )

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        if self.session is None:
            self._serve()
        note = None
        if self._pending is not None:
            note = (
                "the last episode was at its action budget (--reset-every, or the run's --n): "
                "your last action was not run."
            )
        self._pending, self._acted = None, 0
        self.session.new_episode(note)
        self.start = self.default_start

    def done(self, obs: Observation) -> bool:
        if self.task == "flatten" and self.params.end_at_flat and self._acted > 0 and obs.flat:
            self.session.note(
                f"episode {self.session.episode} reached the goal: coverage {obs.coverage:.1%} (C = 96 %)"
            )
            return True
        decision = self.session.wait(obs, can_end=True)
        if decision.kind == "end":
            self.start = decision.start or self.default_start
            return True
        self._pending = decision
        return False

    def act(self, obs: Observation, privileged=None) -> Action:
        decision = self._pending or self.session.wait(obs, can_end=False)
        self._pending = None
        self._acted += 1
        self.session.acted(decision)
        return Action(self.params.primitive, np.array(decision.pick), np.array(decision.place), info={"by": "human"})


@dataclass(frozen=True)
class HumanFoldParams(HumanParams):
    primitive: str = param("fold", doc="what each confirmed pick and place runs: fold (or flatten)")


class HumanFoldPolicy(HumanPolicy):
    """HUMAN folding: the same page, each pick and place a fold; a folding policy of `evaluate fold`."""

    name = "human_fold"
    Params = HumanFoldParams
    task = "fold"
    start = "flat"
