"""ORACLE: a flattening supervisor on privileged simulator state (sim only).

Each action fits the flat template rigidly (rotation or reflection about z, and translation) to the
largest patch of cloth already lying flat, which gives every vertex a target. It then tries a pull
from every pixel that grasps cloth (the grasped vertices predicted with the cell's own grasp rule),
moving the grasp by one grasped vertex's error, predicts where the cloth ends with a rope model and
takes the pull that most reduces the summed distance of all vertices from their targets (height
above the mat included). Fallbacks: drag the layer covering a tucked-under flap off it; pull the
visible vertex farthest from its target; after `patience` actions without gain, a random one of
the `explore` best pulls. With `lookahead` = K > 0 (and the live simulated cell), the K best
pulls by the rope model, one more drawn from the next `explore`, and the fallbacks are each tried
on the simulator and undone, and the one that leaves the highest coverage is taken.

ORACLE_AEP (`OracleAEPPolicy`): ORACLE's candidate picks, each with AEP's place, scored the same way
(the rope model, or the look-ahead); LP0AP1's teacher ceiling.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from collect.cell import Observation, PrivilegedCell, SimulationUnstable
from collect.cell.config import ConfigError, param, parse
from collect.cell.primitives import pick_and_place
from collect.compose import make_cell
from collect.policies import Action, FlatteningPolicy, Policy
from collect.policies.baselines import EdgePullParams, edge_pull, edge_pull_place
from collect.recording.rollout import rollout
from collect.recording.splits import start_rng


def fit_rigid_xy(src: np.ndarray, dst: np.ndarray, mirror: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Kabsch in the plane: R (2, 2), t (2,) minimising sum |R src + t - dst|^2; R a rotation, or
    with `mirror` the best rotation or reflection (the shirt face up or face down)."""
    ms, md = src.mean(0), dst.mean(0)
    u, _, vt = np.linalg.svd((src - ms).T @ (dst - md))
    d = 1.0 if mirror else np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, d]) @ u.T
    return r, md - r @ ms


@dataclass(frozen=True)
class OracleParams:
    visible_layers: float = param(
        3.0, 0.0, 20.0, lo_open=True, doc="a vertex is seen when within this many cloth radii of the depth"
    )
    margin: float = param(0.01, 0.0, 0.2, doc="m: targets kept this far inside the workspace")
    patch_radius: float = param(0.06, 0.0, 0.5, lo_open=True, doc="m: template neighbourhood of each pose proposal")
    inlier_tol: float = param(0.02, 0.0, 0.2, lo_open=True, doc="m: a vertex within this of its target lies flat")
    height_weight: float = param(1.0, 0.0, 10.0)
    min_gain: float = param(0.1, 0.0, 10.0, doc="m: a rope-model pull must gain this much, else a fallback")
    patience: int = param(3, 1, 100, doc="actions without gain before exploring")
    explore: int = param(8, 1, 1000)
    lookahead: int = param(0, 0, 100, doc="best pulls tried on the simulator and undone (0: the rope model alone)")


def place_pixel(obs: Observation, xy: np.ndarray) -> np.ndarray:
    """The pixel whose deprojected surface point lies above world `xy` (one fixed-point step)."""
    cam, top = obs.camera, [obs.camera.width - 1, obs.camera.height - 1]
    p = np.clip(cam.project(np.array([*xy, 0.0])), 0, top)
    z = cam.deproject(p, obs.depth)[2]
    return np.clip(cam.project(np.array([*xy, z])), 0, top)


class Candidate(NamedTuple):
    gain: float  # predicted drop of the summed vertex error (m); 0 for the fallbacks
    pick_px: np.ndarray
    goal_xy: np.ndarray  # world xy the picked point is to land on
    rule: str  # pull | uncover | farthest


def require_privileged(name: str, cell) -> None:
    if not isinstance(cell, PrivilegedCell):
        raise ConfigError(
            f"{name}: needs a simulated cell with privileged state (a PrivilegedCell); {type(cell).__name__} is not one"
        )


def stalled(coverage_history: list, patience: int) -> bool:
    """No new best coverage in the last `patience` actions: the rope model misjudges this state."""
    h, n = coverage_history, patience
    return len(h) > n and max(h[-n:]) <= max(h[:-n])


class OraclePolicy(Policy):
    name = "oracle"
    Params = OracleParams
    needs_privileged = True

    def __init__(self, cell: PrivilegedCell, params=None, *, primitives=None):
        require_privileged(self.name, cell)
        super().__init__(params, workspace=cell.workspace_bounds, primitives=primitives)
        self.cell = cell  # the grasp rule, the rest shape and (look-ahead) the simulator to try pulls on
        self.template = np.asarray(cell.rest_vertices, dtype=np.float64)
        self.radius = float(cell.cloth_radius)
        p = self.params
        d = np.linalg.norm(self.template[:, None] - self.template[None], axis=2)
        self._patches = [np.flatnonzero(row <= p.patch_radius) for row in d]
        self._rest = d  # rest distances between vertices: how far apart the cloth lets them get
        self._last: tuple[np.ndarray, np.ndarray] | None = None
        self.coverage_history: list[int] = []

    @classmethod
    def for_cell(cls, cell, primitives=None, **params) -> OraclePolicy:
        return cls(cell, parse(OracleParams, params, "policy"), primitives=primitives)

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self._last = None
        self.coverage_history = []

    def targets(self, vertices: np.ndarray) -> np.ndarray:
        """Template targets (n, 2) under the rigid pose of the largest flat patch of the cloth.

        Each vertex's template neighbourhood proposes a pose (Kabsch, mirror allowed); the pose that
        puts the most vertices on the mat at their targets (inliers) wins and is refit to them.
        Anchoring on what is already flat leaves it in place; a global fit would average a fold's
        flipped layer in. The targets are then shifted into the workspace.
        """
        xy = vertices[:, :2]
        low = vertices[:, 2] < 3 * self.radius  # on the mat: the bottom layer
        best, count = np.ones(len(xy), bool), 2  # no flat patch of 3 vertices: fit everything
        for nb in self._patches:
            if low[nb].sum() < 3:
                continue
            r, t = fit_rigid_xy(self.template[nb], xy[nb], mirror=True)
            inl = low & (np.linalg.norm(self.template @ r.T + t - xy, axis=1) < self.params.inlier_tol)
            if inl.sum() > count:
                best, count = inl, int(inl.sum())
        r, t = fit_rigid_xy(self.template[best], xy[best], mirror=True)
        target = self.template @ r.T + t
        lo, hi = self.workspace[0] + self.params.margin, self.workspace[1] - self.params.margin
        return target + np.clip(0.0, lo - target.min(0), hi - target.max(0))  # zero when it fits

    def grasp(self, tip: np.ndarray, vertices: np.ndarray) -> np.ndarray:
        """The vertices a flattening pick with the jaws at `tip` takes: the cell's own grasp rule."""
        return self.cell.grasp_ids(tip, vertices)

    def predict(self, xy: np.ndarray, g: np.ndarray, moves: np.ndarray) -> np.ndarray:
        """Cloth xy (m, n, 2) after moving the grasped vertices `g` by each of `moves` (m, 2).

        A rope model: a vertex stays put unless it ends farther from a grasped vertex than their
        rest distance, then it is dragged along the line to that grasped vertex, up to that distance.
        """
        held = xy[g][None] + moves[:, None]  # (m, k, 2)
        off = xy[None, None] - held[:, :, None]  # (m, k, n, 2)
        ratio = np.linalg.norm(off, axis=3) / np.maximum(self._rest[g][None], 1e-9)  # (m, k, n)
        w = ratio.argmax(1)  # the grasped vertex each one is most overstretched from
        worst = np.take_along_axis(ratio, w[:, None], 1)[:, 0]
        anchor = np.take_along_axis(held, w[..., None], 1)  # (m, n, 2)
        pulled = anchor + np.take_along_axis(off, w[:, None, :, None], 1)[:, 0] / np.maximum(worst, 1.0)[..., None]
        pulled[:, g] = held
        return pulled

    def visible(self, obs: Observation, vertices: np.ndarray) -> np.ndarray:
        """Vertices whose own surface is what the depth image shows at their pixel."""
        return obs.camera.visible(vertices, obs.depth, self.params.visible_layers * self.radius)

    def place_pixel(self, obs: Observation, xy: np.ndarray) -> np.ndarray:
        return place_pixel(obs, xy)

    def shape_error(self, verts: np.ndarray):
        """The vertices' targets and the summed distance of cloth xy (..., n, 2) from them."""
        xy = verts[:, :2]
        target = self.targets(verts)
        # Height above the mat is error too (a tented or stacked vertex is not lying flat); a vertex
        # the pull moves is taken to be laid down on the mat.
        height2 = (self.params.height_weight * (verts[:, 2] - self.radius).clip(0)) ** 2

        def error(q):
            moved = np.abs(q - xy).sum(-1) > 1e-9
            return np.sqrt(((target - q) ** 2).sum(-1) + np.where(moved, 0.0, height2)).sum(-1)

        return target, error

    def grasps(self, obs: Observation, verts: np.ndarray):
        """(pixel, jaw tip, grasped vertices) for every pixel a vertex is seen at whose pick grasps cloth."""
        cam, top = obs.camera, [obs.camera.width - 1, obs.camera.height - 1]
        for p in np.unique(np.round(np.clip(cam.project(verts), 0, top)), axis=0):
            tip = cam.deproject(p, obs.depth)
            g = self.grasp(tip, verts)
            if len(g):
                yield p, tip, g

    def pull_gains(self, xy: np.ndarray, error, before: float, g: np.ndarray, moves: np.ndarray) -> np.ndarray:
        """The rope model's drop of the summed error for the grasp `g` moved by each of `moves` (m, 2);
        cloth dragged off the workspace is paid for (twice its distance outside)."""
        lo, hi = self.workspace[0] + self.params.margin, self.workspace[1] - self.params.margin
        pred = self.predict(xy, g, moves)
        return before - error(pred) - 2.0 * (np.clip(lo - pred, 0, None) + np.clip(pred - hi, 0, None)).sum((1, 2))

    def candidates(self, obs: Observation, privileged) -> list[Candidate]:
        """The best pull from each graspable pixel, best first, then the two fallbacks."""
        verts = privileged.vertices
        xy = verts[:, :2]
        target, error = self.shape_error(verts)
        err = target - xy
        before = error(xy)
        out = []
        for p, tip, g in self.grasps(obs, verts):
            # Each grasped vertex's error is a candidate move for the whole grasp.
            gain = self.pull_gains(xy, error, before, g, err[g])
            k = int(np.argmax(gain))
            out.append(Candidate(float(gain[k]), p, tip[:2] + err[g[k]], "pull"))
        out.sort(key=lambda c: -c.gain)
        return out + self.fallbacks(obs, verts, target)

    def fallbacks(self, obs: Observation, verts: np.ndarray, target: np.ndarray) -> list[Candidate]:
        """Uncover a tucked-under flap (when one is), and pull the visible vertex farthest from its target."""
        xy = verts[:, :2]
        err = target - xy
        cam, top = obs.camera, [obs.camera.width - 1, obs.camera.height - 1]
        out = []
        vis = self.visible(obs, verts)
        e = np.linalg.norm(err, axis=1)
        hidden = np.flatnonzero(~vis & (e > self.params.inlier_tol))
        if len(hidden):
            # A flap tucked under: drag the layer covering its worst vertex the other way, by half
            # that vertex's error (the overlap), so the flap trails out from under it.
            h = hidden[np.argmax(e[hidden])]
            cover = np.flatnonzero(vis & (verts[:, 2] > verts[h, 2] + self.radius))
            if len(cover):
                c = cover[np.argmin(np.linalg.norm(xy[cover] - xy[h], axis=1))]
                out.append(Candidate(0.0, np.clip(cam.project(verts[c]), 0, top), xy[c] - err[h] / 2, "uncover"))
        i = int(np.argmax(np.where(vis, e, -1.0)))
        out.append(Candidate(0.0, np.clip(cam.project(verts[i]), 0, top), target[i], "farthest"))
        return out

    def act(self, obs: Observation, privileged) -> Action:
        cands = self.candidates(obs, privileged)
        if self._last is not None and np.abs(privileged.vertices - self._last[0]).max() < 0.003:
            # The last action changed nothing (its grasp missed): do not repeat it.
            cands = [c for c in cands if np.linalg.norm(c.pick_px - self._last[1]) > 10] or cands
        self.coverage_history.append(privileged.true_coverage_px)
        pulls = [c for c in cands if c.rule == "pull"]
        if self.params.lookahead:
            best, info = self._look_ahead(obs, pulls, [c for c in cands if c.rule != "pull"])
        else:
            best, info = self._by_model(cands, pulls), {}
        self._last = (privileged.vertices, best.pick_px)
        return Action(
            "flatten",
            best.pick_px,
            self.place_pixel(obs, best.goal_xy),
            info={"rule": best.rule, "gain_m": best.gain, **info},
        )

    def _by_model(self, cands: list[Candidate], pulls: list[Candidate]) -> Candidate:
        if stalled(self.coverage_history, self.params.patience) and pulls:
            # No gain for `patience` actions: the rope model misjudges this state; try another pull.
            return pulls[self.rng.integers(min(len(pulls), self.params.explore))]
        if pulls and pulls[0].gain >= self.params.min_gain:
            return pulls[0]
        return next((c for c in cands if c.rule != "pull"), cands[0])

    def _look_ahead(
        self, obs: Observation, pulls: list[Candidate], fallbacks: list[Candidate]
    ) -> tuple[Candidate, dict]:
        """Try the `lookahead` best pulls by the rope model, a random one of the next `explore`, and
        the fallbacks on the simulator itself (snapshot, run, measure, restore) and keep the one
        whose result has the highest coverage (the garment mask, what the task measures). The
        trials leave the cell exactly as it was."""
        tried = pulls[: self.params.lookahead]
        rest = pulls[self.params.lookahead : self.params.lookahead + self.params.explore]
        if rest:
            tried.append(rest[int(self.rng.integers(len(rest)))])
        tried += fallbacks
        scores = self.try_on_simulator(obs, [(c.pick_px, self.place_pixel(obs, c.goal_xy)) for c in tried])
        k = int(np.argmax(scores))
        return tried[k], {"predicted_coverage": scores[k], "tried": len(tried)}

    def try_on_simulator(self, obs: Observation, pairs) -> list[float]:
        """The coverage each (pick, place) pixel pair leaves when run on the simulator from this
        state (snapshot, run, measure, restore; -1 where it went unstable)."""

        scores = []
        for pick_px, place_px in pairs:
            snap = self.cell.snapshot()
            try:
                pick_and_place(self.cell, obs, pick_px, place_px, cfg=self.primitives)
                scores.append(self.cell.observe().coverage)
            except SimulationUnstable:
                scores.append(-1.0)
            finally:
                self.cell.restore(snap)
        return scores


# ORACLE's parameters that ORACLE_AEP shares (min_gain is not: every pick it weighs is scored alike,
# none is a fallback).
ORACLE_AEP_SHARED = (
    "visible_layers",
    "margin",
    "patch_radius",
    "inlier_tol",
    "height_weight",
    "patience",
    "explore",
    "lookahead",
)


def _oracle_param(name: str):
    """ORACLE's parameter `name` as OracleParams declares it (default, range, doc): declared once."""
    f = OracleParams.__dataclass_fields__[name]
    lo, hi, lo_open = f.metadata["range"]
    return param(f.default, lo, hi, lo_open=lo_open, doc=f.metadata["doc"])


@dataclass(frozen=True, kw_only=True)
class OracleAEPParams(EdgePullParams):
    visible_layers: float = _oracle_param("visible_layers")
    margin: float = _oracle_param("margin")
    patch_radius: float = _oracle_param("patch_radius")
    inlier_tol: float = _oracle_param("inlier_tol")
    height_weight: float = _oracle_param("height_weight")
    patience: int = _oracle_param("patience")
    explore: int = _oracle_param("explore")
    lookahead: int = _oracle_param("lookahead")


# LP0AP1's pick labels (OracleAEPPolicy.pick_labels): picks within 10 % of the best AEP pull, up to
# 8, one per heatmap blob (the 8 px sigma of the label Gaussians).
PICK_LABEL_TOLERANCE = 0.1
PICK_LABELS_MAX = 8
PICK_LABEL_SPACING_PX = 8.0
NO_PICK_GRASPS = "no pick grasps cloth"
NO_PULL_HELPS = "no AEP pull lowers the shape error"


class AEPCandidate(NamedTuple):
    gain: float  # the rope model's predicted drop of the summed vertex error (m) for this pick's AEP pull
    pick_px: np.ndarray
    place_px: np.ndarray  # AEP's place for the pick
    rule: str  # the ORACLE candidate the pick comes from: pull | uncover | farthest
    k: float  # AEP's place gain


class OracleAEPPolicy(FlatteningPolicy):
    """ORACLE_AEP (sim only): ORACLE's pick with AEP's place, LP0AP1's teacher ceiling (LP0AP1 learns
    ORACLE's picks and places by AEP's rule): the best LP0AP1 can do with a perfect pick predictor.

    Which pick: every pick ORACLE weighs (each pixel a vertex is seen at whose pick grasps cloth,
    its uncover and farthest-vertex fallbacks, rounded to pixels) is given AEP's place, the one
    LP0AP1 computes for that pick (`edge_pull_place`, rounded to a pixel), and scored as ORACLE
    scores its own pulls: with `lookahead` = 0, by the rope model's drop of the summed vertex error
    for moving that pick's grasp to the place, the best taken; after `patience` actions without a
    new best coverage, a random one of the `explore` best, as ORACLE does; with `lookahead` = K > 0,
    the K best by the rope model and a random one of the next `explore` are tried on the simulator
    and undone, and the one leaving the highest coverage is taken. A pick that just changed nothing
    is not repeated (ORACLE's rule). Around it LP0AP1's supervision, shared through
    FlatteningPolicy: recentering, random recovery and the stop at C."""

    name = "oracle_aep"
    Params = OracleAEPParams
    needs_privileged = True

    def __init__(self, cell: PrivilegedCell, params=None, *, primitives=None):
        require_privileged(self.name, cell)
        super().__init__(params, workspace=cell.workspace_bounds, primitives=primitives)
        shared = OracleParams(**{n: getattr(self.params, n) for n in ORACLE_AEP_SHARED})
        self.oracle = OraclePolicy(
            cell, shared, primitives=self.primitives
        )  # its targets, grasps, rope model and simulator trials
        self._last: tuple[np.ndarray, np.ndarray] | None = None
        self.coverage_history: list[int] = []

    @classmethod
    def for_cell(cls, cell, primitives=None, **params) -> OracleAEPPolicy:
        return cls(cell, parse(OracleAEPParams, params, "policy"), primitives=primitives)

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.oracle.reset(rng)
        self._last = None
        self.coverage_history = []

    def act(self, obs: Observation, privileged) -> Action:
        return self.supervisor.intervene(obs) or self.pull(obs, privileged)

    def candidates(self, obs: Observation, privileged) -> list[AEPCandidate]:
        """ORACLE's picks that grasp cloth, each with AEP's place, best by the rope model first."""
        o, verts = self.oracle, privileged.vertices
        xy = verts[:, :2]
        target, error = o.shape_error(verts)
        before = error(xy)
        picks = [(p, tip, g, "pull") for p, tip, g in o.grasps(obs, verts)]
        seen = {tuple(p) for p, *_ in picks}
        for c in o.fallbacks(obs, verts, target):
            p = np.round(c.pick_px)
            if tuple(p) in seen:
                continue
            tip = obs.camera.deproject(p, obs.depth)
            g = o.grasp(tip, verts)
            if len(g):
                picks.append((p, tip, g, c.rule))
        out = []
        for p, tip, g, rule in picks:
            place, k = edge_pull_place(obs, p, self.params)
            place = np.round(place)  # a pixel, as LP0AP1 rounds its place (edge_pull_place has clipped it to the image)
            move = obs.camera.deproject(place, obs.depth)[:2] - tip[:2]
            out.append(AEPCandidate(float(o.pull_gains(xy, error, before, g, move[None])[0]), p, place, rule, k))
        out.sort(key=lambda c: -c.gain)
        return out

    def pick_labels(
        self,
        obs: Observation,
        privileged,
        tolerance: float = PICK_LABEL_TOLERANCE,
        most: int = PICK_LABELS_MAX,
        spacing_px: float = PICK_LABEL_SPACING_PX,
    ) -> tuple[list[AEPCandidate], str | None]:
        """LP0AP1's teacher labels: the picks whose AEP pull, run on the rope model from a copy of
        the cloth's vertices, lowers the shape error by at least (1 - `tolerance`) of the best one's,
        best first, at most `most`, no two closer than `spacing_px` (neighbouring pixels grasp the
        same vertices). Several picks when several are as good, as a person seeing AEP's place
        would mark them. Empty with the reason when no pick qualifies."""
        cands = self.candidates(obs, privileged)
        if not cands:
            return [], NO_PICK_GRASPS
        best = cands[0].gain
        if best <= 0:
            return [], NO_PULL_HELPS
        kept: list[AEPCandidate] = []
        for c in cands:
            if c.gain < (1.0 - tolerance) * best or len(kept) == most:
                break
            if all(np.linalg.norm(c.pick_px - k.pick_px) >= spacing_px for k in kept):
                kept.append(c)
        return kept, None

    def pull(self, obs: Observation, privileged) -> Action:
        p = self.params
        cands = self.candidates(obs, privileged)
        if self._last is not None and np.abs(privileged.vertices - self._last[0]).max() < 0.003:
            # The last action changed nothing (its grasp missed): do not repeat it.
            cands = [c for c in cands if np.linalg.norm(c.pick_px - self._last[1]) > 10] or cands
        self.coverage_history.append(privileged.true_coverage_px)
        if not cands:  # no ORACLE pick grasps cloth
            a = edge_pull(obs, p, self.rng)
            return Action(
                "flatten", a.pick_px, a.place_px, info={"rule": "aep (no ORACLE pick grasps cloth)", **a.info}
            )
        info = {}
        if p.lookahead:
            tried = cands[: p.lookahead]
            rest = cands[p.lookahead : p.lookahead + p.explore]
            if rest:
                tried.append(rest[int(self.rng.integers(len(rest)))])
            scores = self.oracle.try_on_simulator(obs, [(c.pick_px, c.place_px) for c in tried])
            best = tried[int(np.argmax(scores))]
            info = {"predicted_coverage": max(scores), "tried": len(tried)}
        elif stalled(self.coverage_history, p.patience):
            best = cands[int(self.rng.integers(min(len(cands), p.explore)))]
            info = {"explored": True}
        else:
            best = cands[0]
        self._last = (privileged.vertices, best.pick_px)
        return Action(
            "flatten", best.pick_px, best.place_px, info={"rule": best.rule, "gain_m": best.gain, "k": best.k, **info}
        )


def evaluate_oracle(
    episodes: int = 10, max_actions: int = 30, seed: int = 0, cell=None, split: str = "val", **params
) -> dict[str, Any]:
    """Crumple and flatten `episodes` shirts on `cell` (default: the default simulated cell),
    episode i from start i of `split` (collect.recording.splits; a diagnostic of the supervisor: `val`).

    Returns the actions each took to reach the flat threshold (None: not within `max_actions`),
    their mean over the successes, the success rate and each episode's final coverage.
    """

    own = cell is None
    cell = make_cell(cell)
    actions, final = [], []
    try:
        policy = OraclePolicy.for_cell(cell, **params)
        for i in range(episodes):
            r = rollout(cell, policy, start_rng(split, seed, i), max_actions=max_actions)
            actions.append(r.transitions if r.ended == "goal" else None)
            final.append(r.coverage[-1])
    finally:
        if own:
            cell.close()
    done = [n for n in actions if n is not None]
    return {
        "actions_to_flat": actions,
        "mean_actions": float(np.mean(done)) if done else None,
        "success_rate": len(done) / episodes if episodes else 0.0,
        "final_coverage": final,
    }
