"""ORACLE: a flattening supervisor on privileged simulator state (sim only).

Each action fits the flat template rigidly (rotation about z + translation) to the current cloth,
then pulls the visible vertex that is farthest from its template target onto that target.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from collect.cell import Observation
from collect.config import ConfigError
from collect.policies import Action, Policy


def fit_rigid_xy(src: np.ndarray, dst: np.ndarray, mirror: bool = False, weights=None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted Kabsch in the plane: R (2, 2), t (2,) minimising sum w |R src + t - dst|^2; R a
    rotation, or with `mirror` the best rotation or reflection (the shirt face up or face down)."""
    w = np.full(len(src), 1.0 / len(src)) if weights is None else weights / weights.sum()
    ms, md = w @ src, w @ dst
    u, _, vt = np.linalg.svd((src - ms).T @ ((dst - md) * w[:, None]))
    d = 1.0 if mirror else np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, d]) @ u.T
    return r, md - r @ ms


class OraclePolicy(Policy):
    name = "oracle"
    needs_privileged = True

    def __init__(
        self,
        template_xy,
        triangles=None,
        radius: float = 0.004,
        visible_layers: float = 3.0,
        margin: float = 0.01,
        grasp_radius: float = 0.025,
        max_grasp: int = 16,
        patch_radius: float = 0.06,
        inlier_tol: float = 0.02,
        outlier_weight: float = 0.2,
        min_gain: float = 0.1,
        drag_cost: float = 0.0,
        invariant: bool = True,
        facets: bool = True,
        lift: float = 0.0,
        patience: int = 3,
        explore: int = 8,
        workspace=None,
        primitives=None,
    ):
        super().__init__(workspace, primitives)
        self.template = np.asarray(template_xy, dtype=np.float64)
        if self.template.ndim != 2 or self.template.shape[1] != 2 or len(self.template) < 3 or not np.all(np.isfinite(self.template)):
            raise ConfigError(f"oracle.template_xy: expected an (n >= 3, 2) array of finite metres, got shape {self.template.shape}")
        checks = (("radius", radius, 0.0, 0.05), ("visible_layers", visible_layers, 0.0, 20.0), ("margin", margin, 0.0, 0.2))
        for key, v, lo, hi in checks:
            if not (np.isfinite(v) and lo < v <= hi):
                raise ConfigError(f"oracle.{key}={v!r}: expected a value in ({lo}, {hi}]")
        self.radius, self.visible_layers, self.margin = float(radius), float(visible_layers), float(margin)
        self.grasp_radius, self.max_grasp = float(grasp_radius), int(max_grasp)
        self.patch_radius, self.inlier_tol, self.outlier_weight = float(patch_radius), float(inlier_tol), float(outlier_weight)
        self.min_gain, self.drag_cost = float(min_gain), float(drag_cost)
        self.invariant, self.facets = invariant, facets
        self.lift = float(lift)
        self.patience, self.explore = int(patience), int(explore)
        self._last = None
        d = np.linalg.norm(self.template[:, None] - self.template[None], axis=2)
        self._patches = [np.flatnonzero(row <= self.patch_radius) for row in d]
        self._rest = d  # rest distances between vertices: how far apart the cloth lets them get
        self.triangles = None if triangles is None else np.asarray(triangles, dtype=np.int64)
        if self.triangles is not None:
            n = len(self.template)
            edges = {}
            for t, tri in enumerate(self.triangles):
                for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
                    edges.setdefault((min(a, b), max(a, b)), []).append(t)
            self._tri_adj = [[] for _ in self.triangles]
            for ts in edges.values():
                for t in ts:
                    self._tri_adj[t].extend(u for u in ts if u != t)
            self._vert_adj = np.eye(n, dtype=bool)
            for a, b in edges:
                self._vert_adj[a, b] = self._vert_adj[b, a] = True

    @classmethod
    def for_cell(cls, cell, **kwargs) -> "OraclePolicy":
        kwargs.setdefault("radius", cell.config.garment.radius)
        kwargs.setdefault("workspace", cell.workspace_bounds)
        kwargs.setdefault("grasp_radius", cell.config.tool.grasp_radius)
        kwargs.setdefault("max_grasp", cell.config.tool.max_grasp_vertices)
        kwargs.setdefault("triangles", cell.mesh.triangles)
        return cls(cell.mesh.vertices, **kwargs)

    def targets(self, vertices: np.ndarray) -> np.ndarray:
        """Template targets (n, 2) under the rigid pose of the largest flat patch of the cloth.

        Each vertex's template neighbourhood proposes a pose (Kabsch); the pose that puts the most
        vertices on the mat at their targets (inliers) wins and is refit to them. Anchoring on what
        is already flat leaves it in place; a global fit would average a fold's flipped layer in.
        """
        xy = vertices[:, :2]
        low = vertices[:, 2] < 3 * self.radius  # on the mat: the bottom layer
        best = (-1, None)
        for nb in self._patches:
            if low[nb].sum() < 3:
                continue
            r, t = fit_rigid_xy(self.template[nb], xy[nb], mirror=True)
            inl = low & (np.linalg.norm(self.template @ r.T + t - xy, axis=1) < self.inlier_tol)
            if inl.sum() > best[0]:
                best = (int(inl.sum()), inl)
        # The flat patch sets the pose, the rest (down-weighted) keeps the targets around the cloth
        # while that patch is small: moving the whole shirt flattens nothing.
        w = np.where(best[1], 1.0, self.outlier_weight) if best[0] >= 3 else np.ones(len(xy))
        r, t = fit_rigid_xy(self.template, xy, mirror=True, weights=w)
        target = self.template @ r.T + t
        lo, hi = self.workspace[0] + self.margin, self.workspace[1] - self.margin
        self._fit = (w / w.sum(), np.linalg.det(r) < 0)
        return target + np.clip(0.0, lo - target.min(0), hi - target.max(0))  # zero when it fits

    def local_targets(self, vertices: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Flap unfoldings: (vertex ids, targets) that flip each facet over an adjacent one.

        A facet is a connected patch of triangles facing the same way (up or down); a fold turns the
        cloth over, so the facet beside it across the fold faces the other way. Fitting the template
        to that neighbour and laying the facet out in its frame unfolds the fold.
        """
        v = vertices
        tri = self.triangles
        nrm = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
        nz = nrm[:, 2] / np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)
        sign = np.where(nz > 0.3, 1, np.where(nz < -0.3, -1, 0))
        label = -np.ones(len(tri), dtype=int)
        groups = []
        for t0 in range(len(tri)):
            if label[t0] >= 0 or sign[t0] == 0:
                continue
            stack, members = [t0], []
            label[t0] = len(groups)
            while stack:
                t = stack.pop()
                members.append(t)
                for u in self._tri_adj[t]:
                    if label[u] < 0 and sign[u] == sign[t0]:
                        label[u] = len(groups)
                        stack.append(u)
            groups.append((sign[t0], np.unique(tri[members])))
        out = []
        xy = v[:, :2]
        for i, (si, vi) in enumerate(groups):
            near = self._vert_adj[vi].any(0)  # vi and its one-ring: reaches across a vertical fold triangle
            for j, (sj, vj) in enumerate(groups):
                if sj == si or len(vj) < 4 or not near[vj].any():
                    continue
                r, t = fit_rigid_xy(self.template[vj], xy[vj], mirror=True)
                out.append((vi, self.template[vi] @ r.T + t))
        return out

    def shape_error(self, xy: np.ndarray) -> np.ndarray:
        """Sum of vertex distances to the template refit (same weights and handedness) for each
        cloth (m, n, 2): blind to where the shirt lies, so moving it whole gains nothing."""
        w, mirrored = self._fit
        a = self.template * ([-1.0, 1.0] if mirrored else [1.0, 1.0])
        a = a - w @ a
        mean = np.einsum("j,mjk->mk", w, xy)
        b = xy - mean[:, None]
        dot = np.einsum("j,mj->m", w, (a[None] * b).sum(2))
        cross = np.einsum("j,mj->m", w, a[None, :, 0] * b[..., 1] - a[None, :, 1] * b[..., 0])
        th = np.arctan2(cross, dot)
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        fit = np.stack([c * a[:, 0] - s * a[:, 1], s * a[:, 0] + c * a[:, 1]], axis=2) + mean[:, None]
        return np.linalg.norm(fit - xy, axis=2).sum(1)

    def grasp(self, tip: np.ndarray, vertices: np.ndarray) -> np.ndarray:
        """The vertices a flattening pick with the jaws at `tip` takes (SimCell.close_gripper's rule)."""
        horiz = np.linalg.norm(vertices[:, :2] - tip[:2], axis=1)
        z = vertices[:, 2]
        ok = (horiz <= self.grasp_radius) & (z >= tip[2] - 2 * self.radius) & (z <= tip[2] + 2 * self.radius + 0.01)
        ids = np.flatnonzero(ok)
        return ids[np.argsort(horiz[ids], kind="stable")][: self.max_grasp]

    def place_pixel(self, obs: Observation, xy: np.ndarray) -> np.ndarray:
        """The pixel whose deprojected surface point lies above world `xy` (one fixed-point step)."""
        cam, top = obs.camera, [obs.camera.width - 1, obs.camera.height - 1]
        p = np.clip(cam.project(np.array([*xy, 0.0])), 0, top)
        z = cam.deproject(p, obs.depth)[2]
        return np.clip(cam.project(np.array([*xy, z])), 0, top)

    def predict(self, xy: np.ndarray, g: np.ndarray, moves: np.ndarray) -> np.ndarray:
        """Cloth xy (m, n, 2) after moving the grasped vertices `g` by each of `moves` (m, 2).

        A rope model: a vertex stays put unless it ends farther from a grasped vertex than their
        rest distance, then it is dragged along the line to that grasped vertex, up to that distance.
        """
        held = xy[g][None] + moves[:, None]  # (m, k, 2)
        off = xy[None, None] - held[:, :, None]  # (m, k, n, 2)
        d, h = self._rest[g], self.lift
        reach = np.where(d > h, np.sqrt(np.maximum(d * d - h * h, 0.0)), d)
        ratio = np.linalg.norm(off, axis=3) / np.maximum(reach[None], 1e-9)  # (m, k, n)
        w = ratio.argmax(1)  # the grasped vertex each one is most overstretched from
        worst = np.take_along_axis(ratio, w[:, None], 1)[:, 0]
        anchor = np.take_along_axis(held, w[..., None], 1)  # (m, n, 2)
        pulled = anchor + np.take_along_axis(off, w[:, None, :, None], 1)[:, 0] / np.maximum(worst, 1.0)[..., None]
        pulled[:, g] = held
        return pulled

    def visible(self, obs: Observation, vertices: np.ndarray) -> np.ndarray:
        """Vertices whose own surface is what the depth image shows at their pixel."""
        cam = obs.camera
        z_cam = (vertices @ cam.camera_from_world[:3, :3].T + cam.camera_from_world[:3, 3])[:, 2]
        uv = np.round(cam.project(vertices)).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        uv = uv.clip(0, [cam.width - 1, cam.height - 1])
        return inside & (obs.depth[uv[:, 1], uv[:, 0]] >= z_cam - self.visible_layers * self.radius)

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self._last = None

    def candidates(self, obs: Observation, privileged) -> list[tuple[float, np.ndarray, np.ndarray, str]]:
        """(predicted gain, pick pixel, goal xy, rule), best first: one per pick pixel, then the fallbacks."""
        verts = privileged.vertices
        xy = verts[:, :2]
        target = self.targets(verts)
        err = target - xy
        score = self.shape_error if self.invariant else (lambda q: np.linalg.norm(target[None] - q, axis=2).sum(1))
        before = score(xy[None])[0]
        cam, top = obs.camera, [obs.camera.width - 1, obs.camera.height - 1]
        picks = np.unique(np.round(np.clip(cam.project(verts), 0, top)), axis=0)
        alts = [[] for _ in verts]
        if self.triangles is not None and self.facets:
            for ids, tg in self.local_targets(verts):
                for i, q in zip(ids, tg):
                    alts[i].append(q - xy[i])
        out = []
        lo, hi = self.workspace[0] + self.margin, self.workspace[1] - self.margin
        for p in picks:
            tip = cam.deproject(p, obs.depth)
            g = self.grasp(tip, verts)
            if len(g) == 0:
                continue
            moves = np.array([err[k] for k in g] + [m for k in g for m in alts[k]])
            pred = self.predict(xy, g, moves)
            after = score(pred) + self.drag_cost * np.linalg.norm(pred - xy, axis=2).sum(1)
            after = after + 2.0 * (np.clip(lo - pred, 0, None) + np.clip(pred - hi, 0, None)).sum((1, 2))
            k = int(np.argmax(before - after))
            out.append((float(before - after[k]), p, tip[:2] + moves[k], "pull"))
        out.sort(key=lambda c: -c[0])
        vis = self.visible(obs, verts)
        e = np.linalg.norm(err, axis=1)
        hidden = np.flatnonzero(~vis & (e > self.inlier_tol))
        if len(hidden):
            h = hidden[np.argmax(e[hidden])]
            cover = np.flatnonzero(vis & (verts[:, 2] > verts[h, 2] + self.radius))
            if len(cover):
                c = cover[np.argmin(np.linalg.norm(xy[cover] - xy[h], axis=1))]
                out.append((0.0, np.clip(cam.project(verts[c]), 0, top), xy[c] - err[h] / 2, "uncover"))
        i = int(np.argmax(np.where(vis, e, -1.0)))
        out.append((0.0, np.clip(cam.project(verts[i]), 0, top), target[i], "farthest"))
        return out

    def act(self, obs: Observation, privileged) -> Action:
        cands = self.candidates(obs, privileged)
        self.coverage_history.append(privileged.true_coverage_px)
        h = self.coverage_history
        if self._last is not None and np.abs(privileged.vertices - self._last[0]).max() < 0.003:
            # The last action changed nothing (a missed grasp): do not repeat it.
            cands = [c for c in cands if np.linalg.norm(c[1] - self._last[1]) > 10] or cands
        if len(h) > self.patience and max(h[-self.patience:]) <= max(h[: -self.patience]):
            # Stuck in a state no single predicted-best pull improves: try one of the next best.
            pulls = [c for c in cands if c[3] == "pull"][: self.explore]
            best = pulls[self.rng.integers(len(pulls))] if pulls else cands[0]
        else:
            best = cands[0] if cands[0][0] >= self.min_gain else next(c for c in cands if c[3] != "pull")
        self._last = (privileged.vertices, best[1])
        gain, pick, goal, rule = best
        return Action("flatten", pick, self.place_pixel(obs, goal), info={"rule": rule, "gain_m": gain})

    def config(self) -> dict[str, Any]:
        keys = ("radius", "visible_layers", "margin")
        return {"name": self.name, "workspace": self.workspace.tolist(), **{k: getattr(self, k) for k in keys}}


def evaluate_oracle(episodes: int = 10, max_actions: int = 30, seed: int = 0, **policy_kwargs) -> dict[str, Any]:
    """Crumple and flatten `episodes` shirts (rng = default_rng([seed, i])); actions to 96 % each."""
    from collect import perception, primitives
    from collect.policies import FLAT_THRESHOLD
    from collect.sim import SimCell

    cell = SimCell()
    actions, final = [], []
    try:
        for i in range(episodes):
            rng = np.random.default_rng([seed, i])
            cell.reset()
            primitives.crumple(cell, rng)
            policy = OraclePolicy.for_cell(cell, **policy_kwargs)
            policy.reset(rng)
            obs = cell.observe()
            n = None
            for t in range(max_actions + 1):
                if perception.coverage(perception.garment_mask(obs.rgb)) >= FLAT_THRESHOLD:
                    n = t
                    break
                if t == max_actions:
                    break
                a = policy.act(obs, cell.privileged(obs.depth))
                primitives.run_primitive(cell, obs, a.primitive, a.pick_px, a.place_px, rng)
                obs = cell.observe()
            actions.append(n)
            final.append(perception.coverage(perception.garment_mask(obs.rgb)))
    finally:
        cell.close()
    done = [n for n in actions if n is not None]
    return {
        "actions_to_flat": actions,
        "mean_actions": float(np.mean(done)) if done else None,
        "success_rate": len(done) / episodes,
        "final_coverage": final,
    }
