"""Folding: the simulated fold demonstrator, a recorded demonstration, and ASM.

The paper folds the flat T-shirt in about 4 folding pick-and-places from a single human demonstration
(ASM), from two (LP0LP1), or by a person at the GUI (HUMAN). In simulation the demonstrator
`FoldOraclePolicy` stands in for the person: on privileged state it runs the fold sequence below,
expressed in the flat garment's own frame and moved with the shirt's rigid pose. A
`FoldDemonstration` records one run from the centred flat shirt: ASM's template and its pick and
place pixels, and the folded GOAL image the fold metrics compare against.

The sequence (garment frame: x across the chest, y from hem to collar): each sleeve folded back
over the body along the body's side (its end mirrored across the side seam), then the body in half,
hem onto shoulders, picked inside the left hem corner: that fold drags the rest of the hem up with
it. The result is a rectangle of the body's width and half its length, sleeves inside. Folds that
move a point further than the cloth between it and the fold line can reach (a sleeve to the centre
line, the hem's middle onto the collar) and a fourth fold (the right hem corner, or the body in
half again) pile this cloth up instead. Picks lie inside the corners, so the jaws take two or three
vertices.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from collect.cell import Observation, PrivilegedCell, perception
from collect.cell.config import ConfigError, param, parse
from collect.cell.perception import GarmentPerception
from collect.policies import Action, Policy
from collect.policies.oracle import fit_rigid_xy, place_pixel
from collect.recording.rollout import rollout

FOLD_STEPS = ("left sleeve in", "right sleeve in", "hem onto shoulders")
# The garment families the fold sequence is written for (sleeves folded in, then the body in half);
# the others have no sleeves or no body to fold this way (docs/garments.md).
FOLDABLE_FAMILIES = ("tshirt", "longsleeve")


def check_foldable(family: str, where: str) -> None:
    """Refuse folding a garment family the fold sequence is not written for, naming it and the ones it is."""
    if family not in FOLDABLE_FAMILIES:
        raise ConfigError(
            f"{where}: cell.garment.family={family!r} cannot be folded: the folds (sleeves in, then the body in "
            f"half) are written for the shirt families {', '.join(FOLDABLE_FAMILIES)}; flatten it instead"
        )


def fold_sequence(rest: np.ndarray, keypoints: dict[str, int]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The folds of FOLD_STEPS as (rest-frame xy to pick, rest-frame xy to place it at), sized by
    the garment."""
    k = {name: rest[i] for name, i in keypoints.items()}
    side = float(k["right_base"][0])  # the body's half width: the side seams lie at +-side
    hem, collar = float(k["left_base"][1]), float(k["collar"][1])
    sleeve_x, sleeve_y = abs(float(k["right_sleeve"][0])), float(k["right_sleeve"][1])
    inset = 0.1 * side  # a pick inside the corner: the jaws take more than the corner vertex
    end_x = sleeve_x - inset  # the sleeve's end, mirrored across the side seam
    corner_y, shoulder_y = hem + 0.04 * (collar - hem), collar - 0.05 * (collar - hem)
    folds = []
    for sign in (-1.0, 1.0):
        folds.append(((sign * end_x, sleeve_y), (sign * (2 * side - end_x), sleeve_y)))
    folds.append(((-(side - inset), corner_y), (-(side - inset), shoulder_y)))
    return [(np.array(a), np.array(b)) for a, b in folds]


@dataclass(frozen=True)
class FoldOracleParams:
    actions: int = param(len(FOLD_STEPS), 1, len(FOLD_STEPS), doc="folds of the sequence to run")


class FoldOraclePolicy(Policy):
    """The fold demonstrator (sim only): the fold sequence on privileged state, its picks and places
    moved with the shirt's rigid pose at the start (a fold moves no cloth a later fold picks)."""

    name = "fold_oracle"
    Params = FoldOracleParams
    task = "fold"
    needs_privileged = True
    start = "flat_pose"

    def __init__(self, cell: PrivilegedCell, params=None, *, primitives=None):
        if not isinstance(cell, PrivilegedCell):
            raise ConfigError(
                "fold_oracle: needs a simulated cell with privileged state (a PrivilegedCell); "
                f"{type(cell).__name__} is not one"
            )
        mesh = getattr(cell, "mesh", None)
        if mesh is not None:
            check_foldable(mesh.family, "fold_oracle")
        super().__init__(params, workspace=cell.workspace_bounds, primitives=primitives)
        self.rest = np.asarray(cell.rest_vertices, np.float64)
        self.sequence = fold_sequence(self.rest, cell.privileged().keypoint_ids)
        self.pose: tuple[np.ndarray, np.ndarray] | None = None
        self.taken = 0

    @classmethod
    def for_cell(cls, cell, primitives=None, **params) -> FoldOraclePolicy:
        return cls(cell, parse(FoldOracleParams, params, "policy"), primitives=primitives)

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.pose, self.taken = None, 0

    def done(self, obs: Observation) -> bool:
        return self.taken >= self.params.actions

    def act(self, obs: Observation, privileged) -> Action:
        verts = privileged.vertices
        if self.pose is None:  # the flat shirt's rigid pose, fixed for the episode
            self.pose = fit_rigid_xy(self.rest, verts[:, :2])
        r, t = self.pose
        point, target = self.sequence[self.taken]
        pick = place_pixel(obs, r @ point + t)
        place = place_pixel(obs, r @ target + t)
        self.taken += 1
        return Action("fold", pick, place, info={"fold_step": self.taken, "fold": FOLD_STEPS[self.taken - 1]})


class FoldError(ValueError):
    """A demonstration file that is missing or malformed, or a cell that cannot record one."""


@dataclass(frozen=True)
class FoldDemonstration:
    """One fold demonstration from the flat shirt: the template T (its image), the pick and place
    pixels of each fold on it, and the folded result (GOAL)."""

    template_rgb: np.ndarray  # (H, W, 3) uint8: the flat shirt before the first fold
    picks: np.ndarray  # (n, 2) pixels on the template
    places: np.ndarray  # (n, 2)
    goal_rgb: np.ndarray  # (H, W, 3) uint8: after the last fold
    perception: GarmentPerception

    @property
    def template_mask(self) -> np.ndarray:
        return self.perception.mask(self.template_rgb)

    @property
    def goal_mask(self) -> np.ndarray:
        return self.perception.mask(self.goal_rgb)

    def save(self, path) -> None:
        np.savez_compressed(
            Path(path),
            template_rgb=self.template_rgb,
            picks=self.picks,
            places=self.places,
            goal_rgb=self.goal_rgb,
            perception=np.array(json.dumps(self.perception.to_dict())),
        )

    @classmethod
    def load(cls, path) -> FoldDemonstration:
        path = Path(path)
        if not path.is_file():
            raise FoldError(f"demo={path}: no such file (record one with FoldDemonstration.record or save)")
        with open(path, "rb") as f:
            head = f.read(4)
        if head != b"PK\x03\x04":  # np.load would try anything else as a pickle and suggest loading it unsafely
            what = "an empty file" if not head else "not a .npz archive"
            raise FoldError(
                f"demo={path}: not a fold demonstration ({what}); expected one written by FoldDemonstration.save "
                "(a folding evaluation records DIR/goal.npz)"
            )
        try:
            with np.load(path, allow_pickle=False) as f:
                d = cls(
                    f["template_rgb"],
                    f["picks"],
                    f["places"],
                    f["goal_rgb"],
                    GarmentPerception.from_dict(json.loads(str(f["perception"]))),
                )
        except (OSError, KeyError, ValueError) as err:
            raise FoldError(
                f"demo={path}: not a fold demonstration with template_rgb, picks, places, goal_rgb, perception ({err})"
            ) from err
        if d.picks.shape != d.places.shape or d.picks.ndim != 2 or d.picks.shape[1] != 2:
            raise FoldError(
                f"demo={path}: picks {d.picks.shape} and places {d.places.shape}: expected two (n, 2) arrays"
            )
        return d

    @classmethod
    def for_cell(cls, cell, path=None, primitives=None) -> FoldDemonstration:
        """The demonstration at `path` if given, else the simulated cell's own (recorded)."""
        return cls.load(path) if path else cls.record(cell, primitives)

    @classmethod
    def record(cls, cell: PrivilegedCell, primitives=None) -> FoldDemonstration:
        """The fold demonstrator's run on `cell` from the centred flat shirt; the cell is restored
        to its state before."""

        if not isinstance(cell, PrivilegedCell):
            raise FoldError(
                f"{type(cell).__name__}: a real cell needs a recorded demonstration file (policy.demo=PATH)"
            )
        snap = cell.snapshot()
        try:
            actions = []
            r = rollout(
                cell,
                FoldOraclePolicy.for_cell(cell, primitives),
                np.random.default_rng(0),
                max_actions=len(FOLD_STEPS),
                primitive_config=primitives,
                start="flat",
                on_step=actions.append,
            )
            if r.ended != "goal":
                raise FoldError(f"the fold demonstration ended early: {r.ended}")
            return cls(
                r.first.rgb,
                np.array([t.action.pick_px for t in actions]),
                np.array([t.action.place_px for t in actions]),
                r.last.rgb,
                r.first.perception,
            )
        finally:
            cell.restore(snap)


@dataclass(frozen=True)
class ASMParams:
    demo: str | None = None  # a recorded FoldDemonstration .npz; None: the simulated cell records its own
    step_deg: float = param(1.0, 0.01, 90.0, doc="rotation sweep step of the shape match")


class ASMPolicy(Policy):
    """ASM (analytic shape matching): the demonstration's folds, moved onto the observed shirt by
    the rotation (a 1 degree sweep about the centres of mass) that best overlays the template's
    mask on the observed one, found once on the flat shirt (the policy is open-loop); picks and
    places projected onto the garment mask, as the paper's."""

    name = "asm"
    Params = ASMParams
    task = "fold"
    start = "flat_pose"

    def __init__(self, params=None, *, demo: FoldDemonstration, **kwargs):
        super().__init__(params, **kwargs)
        self.demo = demo
        self.match: tuple[float, np.ndarray] | None = None
        self.taken = 0

    @classmethod
    def for_cell(cls, cell, primitives=None, **params) -> ASMPolicy:
        p = parse(ASMParams, params, "policy")
        return cls(
            p,
            demo=FoldDemonstration.for_cell(cell, p.demo, primitives),
            workspace=cell.workspace_bounds,
            primitives=primitives,
        )

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.match, self.taken = None, 0

    def done(self, obs: Observation) -> bool:
        return self.taken >= len(self.demo.picks)

    def act(self, obs: Observation, privileged=None) -> Action:
        if not obs.mask.any():
            return Action("drop", info={"reason": "no garment in view"})
        if self.match is None:
            theta, m, _ = perception.match_rotation(obs.mask, self.demo.template_mask, self.params.step_deg)
            self.match = (theta, m)
        theta, m = self.match
        top = [obs.camera.width - 1, obs.camera.height - 1]
        pick, place = (
            np.clip(perception.transform_pixels(m, p)[0], 0, top)
            for p in (self.demo.picks[self.taken], self.demo.places[self.taken])
        )
        pick, place = (
            perception.into_garment(obs.mask, p, 0.0) for p in (pick, place)
        )  # the paper projects both onto the mask
        self.taken += 1
        return Action("fold", pick, place, info={"fold_step": self.taken, "theta_deg": theta})
