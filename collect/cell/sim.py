"""`SimCell`: the fold cell simulated in MuJoCo with a flex-cloth T-shirt.

The tool is a mocap body with no collision geometry; closing the gripper attaches the cloth
vertices under the jaws to it through a pool of `connect` equality constraints declared in the
model (re-pointed and switched on at grasp time), opening switches them off. Each cloth vertex is
a body on three slide joints, so qpos holds every vertex's displacement from the flat mesh.
"""

from __future__ import annotations

import copy
import importlib.util
import os
from collections.abc import Mapping
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering on Mesa; must precede `import mujoco`

import cv2
import mujoco
import numpy as np

from collect.cell import (
    TOP_DOWN,
    Observation,
    PrivilegedCell,
    SimState,
    SimulationUnstable,
)
from collect.cell.camera import CameraInfo, overhead_camera
from collect.cell.config import SimCellConfig
from collect.cell.garment import KEYPOINT_NAMES, GarmentMesh, build_garment
from collect.cell.look import MAT_CHECKS, Look, draw_look
from collect.cell.look import TEXTURE_PX as LOOK_TEXTURE_PX
from collect.cell.perception import GarmentPerception

STOW_POSITION = np.array([0.0, 0.0, 1.5])  # above and behind the camera: out of its view
HEADLIGHT = 0.45  # the headlight's ambient and diffuse level
DIRECTIONAL_LIGHT = 0.3  # the overhead directional light's diffuse level
LOOK_ATTEMPTS = 20  # looks drawn at most until the colour rule finds the flat garment
LOOK_MIN_IOU = 0.97  # the colour rule's mask of the flat garment against its true pixels
GRASP_SLOT = "grasp{}"


def _outline_vertices(triangles: np.ndarray, n: int) -> np.ndarray:
    """(n,) bool: the vertices on the mesh's outline (on an edge that only one triangle has)."""
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    hem = np.zeros(n, bool)
    hem[unique[counts == 1].ravel()] = True
    return hem


class SimCell(PrivilegedCell):
    def __init__(self, config: SimCellConfig | Mapping[str, Any] | None = None, **overrides):
        if not isinstance(config, SimCellConfig):
            raw = dict(config or {})
            raw.update(overrides)
            config = SimCellConfig.from_dict(raw)
        self.config = config
        # Any garment family (config.garment.family), or a user's mesh file; the default is the calibrated shirt.
        self.mesh: GarmentMesh = build_garment(config.garment)
        self.model = mujoco.MjModel.from_xml_string(self._mjcf())
        self.data = mujoco.MjData(self.model)
        if self.model.nq != 3 * self.model.nflexvert:  # lay_flat writes vertex poses through qpos
            raise RuntimeError(f"model: {self.model.nq} joint coordinates, expected 3 per cloth vertex")
        self._slots = [self.model.equality(GRASP_SLOT.format(i)).id for i in range(config.tool.max_grasp_vertices)]
        self._vert_body = self.model.flex_vertbodyid[: self.model.nflexvert].copy()
        self._edges = self.model.flex_edge[: self.model.nflexedge].copy()
        # (edge, triangle) pairs sharing a vertex: fixed by the mesh, excluded from self_intersections
        self._edge_in_triangle = (self._edges[:, None, :, None] == self.mesh.triangles[None, :, None, :]).any((2, 3))
        self._hem = _outline_vertices(self.mesh.triangles, len(self.mesh.vertices))  # the cloth's free edge
        w, h = config.camera.width, config.camera.height
        self._camera = overhead_camera(w, h, config.camera.fovy, (0.0, 0.0), config.camera.distance)
        self._gl: mujoco.GLContext | None = None
        self._grasped: list[int] = []
        self._skipped_time = 0.0
        self.instabilities = 0  # how often the cell had to be reset after an unstable step
        self.grasp_slips = 0  # how often a grasp slipped out of the jaws (tool.grasp_strength)
        self._perception: GarmentPerception | None = None
        self.look: Look | None = None  # this episode's drawn look (cell.look.randomize), None: as configured
        self.lay_flat()

    # ---- model -------------------------------------------------------------------------------
    def _mjcf(self) -> str:
        c = self.config
        g, p, cam = c.garment, c.physics, c.camera
        r = g.radius
        points = " ".join(f"{x:.6f} {y:.6f} {r:.6f}" for x, y in self.mesh.vertices)
        elements = " ".join(f"{a} {b} {e}" for a, b, e in self.mesh.triangles)
        rgba = " ".join(f"{v:.4f}" for v in (*g.color, 1.0))
        mat = " ".join(f"{v:.4f}" for v in (*p.mat_color, 1.0))
        headlight, light = " ".join([str(HEADLIGHT)] * 3), " ".join([str(DIRECTIONAL_LIGHT)] * 3)
        if c.look.randomize:  # textures whose pixels apply_look writes; the default model has none
            v = self.mesh.vertices
            uv = (v - v.min(0)) / np.maximum(v.max(0) - v.min(0), 1e-9)
            n, k = LOOK_TEXTURE_PX, MAT_CHECKS
            assets = f"""
  <asset>
    <texture name="garment_tex" type="2d" builtin="flat" rgb1="1 1 1" width="{n}" height="{n}"/>
    <material name="garment_mat" texture="garment_tex" specular="0"/>
    <texture name="mat_tex" type="2d" builtin="flat" rgb1="1 1 1" width="{n}" height="{n}"/>
    <material name="mat_mat" texture="mat_tex" texrepeat="{k} {k}" specular="0"/>
  </asset>"""
            mat_look = 'material="mat_mat"'
            cloth_look = 'material="garment_mat" texcoord="' + " ".join(f"{a:.6f} {b:.6f}" for a, b in uv) + '"'
        else:
            assets, mat_look, cloth_look = "", f'rgba="{mat}"', f'rgba="{rgba}"'
        slots = "\n".join(
            f'    <connect name="{GRASP_SLOT.format(i)}" body1="tool" body2="shirt_0" anchor="0 0 0" active="false"/>'
            for i in range(c.tool.max_grasp_vertices)
        )
        return f"""
<mujoco model="foldcell">
  <option timestep="{p.timestep}" integrator="discrete" solver="CG" iterations="{p.iterations}" cone="{p.cone}"/>
  <visual>
    <global offwidth="{cam.width}" offheight="{cam.height}"/>
    <headlight ambient="{headlight}" diffuse="{headlight}" specular="0 0 0"/>
    <map znear="0.05" zfar="4"/>
  </visual>{assets}
  <worldbody>
    <light directional="true" pos="0 0 2" dir="0 0 -1" diffuse="{light}" specular="0 0 0" castshadow="false"/>
    <!-- A plane collides everywhere; its drawn size only needs to fill the camera's view. -->
    <geom name="mat" type="plane" size="2 2 0.01" {mat_look} friction="{p.mat_friction} 0.005 0.0001" \
priority="{p.mat_priority}"/>
    <camera name="overhead" pos="0 0 {cam.distance}" fovy="{cam.fovy}" mode="fixed"/>
    <body name="tool" mocap="true" pos="{STOW_POSITION[0]} {STOW_POSITION[1]} {STOW_POSITION[2]}">
      <geom type="cylinder" size="0.012 0.04" pos="0 0 0.04" rgba="0.6 0.6 0.6 1" contype="0" conaffinity="0"/>
    </body>
    <flexcomp name="shirt" type="direct" dim="2" radius="{r}" mass="{self.garment_mass}" {cloth_look}
              point="{points}" element="{elements}">
      <elasticity young="{g.young}" poisson="{g.poisson}" thickness="{g.thickness}" elastic2d="both" \
damping="{g.damping}"/>
      <contact selfcollide="{"auto" if g.selfcollide else "none"}" condim="3" friction="{g.friction}"/>
    </flexcomp>
  </worldbody>
  <equality>
{slots}
  </equality>
</mujoco>"""

    @property
    def garment_mass(self) -> float:
        """kg: the garment's areal density times its flat area when the config gives one, else its mass."""
        g = self.config.garment
        return g.mass if g.areal_density is None else g.areal_density * self.mesh.area

    # ---- Cell interface ----------------------------------------------------------------------
    @property
    def camera(self) -> CameraInfo:
        return self._camera

    @property
    def workspace_bounds(self) -> np.ndarray:
        hx, hy = self.config.workspace.size_x / 2, self.config.workspace.size_y / 2
        return np.array([[-hx, -hy], [hx, hy]])

    @property
    def nominal_speed(self) -> float:
        return self.config.tool.speed

    @property
    def time(self) -> float:
        return float(self.data.time) + self._skipped_time

    def reset(self, start: str = "flat", rng: np.random.Generator | None = None, primitives=None) -> None:
        if self.config.look.randomize and rng is not None:
            self.randomize_look(rng.spawn(1)[0])  # a child generator: the episode's own draws are unchanged
        super().reset(start, rng, primitives)

    def randomize_look(self, rng: np.random.Generator) -> Look:
        """Draw looks from `rng` until the colour rule finds the flat garment (mask IoU >= LOOK_MIN_IOU)
        and apply it; a cell whose configured looks never pass raises ValueError."""
        cfg = self.config
        worst = None
        for _ in range(LOOK_ATTEMPTS):
            look = draw_look(cfg.look, rng, cfg.garment.color, cfg.physics.mat_color)
            self.apply_look(look)
            try:
                obs, _ = self.flat_view()
            except ValueError as err:  # garment and mat colours too alike
                worst = str(err)
                continue
            truth = self.true_coverage_mask(self._flat_data().flexvert_xpos)
            iou = float((obs.mask & truth).sum() / max(1, (obs.mask | truth).sum()))
            if iou >= LOOK_MIN_IOU:
                return look
            worst = f"mask IoU {iou:.3f} < {LOOK_MIN_IOU}"
        raise ValueError(f"cell.look: no look of {LOOK_ATTEMPTS} drawn is one the colour rule can see ({worst})")

    def apply_look(self, look: Look) -> None:
        """Put `look` in the model: textures, lights and the camera (a cell built with look.randomize)."""
        if not self.config.look.randomize:
            raise ValueError("apply_look: the cell was built without cell.look.randomize=true (it has no textures)")
        m = self.model
        for name, image in (("garment_tex", look.garment_texture), ("mat_tex", look.mat_texture)):
            tex = m.texture(name)
            adr, size = int(m.tex_adr[tex.id]), image.size
            m.tex_data[adr : adr + size] = image.reshape(-1)
            if self._gl is not None:
                self._gl.make_current()
                mujoco.mjr_uploadTexture(m, self._mjr, tex.id)
        m.vis.headlight.ambient[:] = HEADLIGHT * look.light_scale
        m.vis.headlight.diffuse[:] = HEADLIGHT * look.light_scale
        m.light_diffuse[0] = DIRECTIONAL_LIGHT * look.light_scale
        m.light_dir[0] = look.light_dir
        cam = self.config.camera
        dx, dy, dz = look.camera_offset
        m.cam_pos[m.camera("overhead").id] = (dx, dy, cam.distance + dz)
        self._camera = overhead_camera(cam.width, cam.height, cam.fovy, (dx, dy), cam.distance + dz)
        mujoco.mj_forward(m, self.data)
        self._flat = None  # rebuilt with the moved camera
        self._perception = None  # measured again on this look
        self.look = look

    @property
    def perception(self) -> GarmentPerception:
        """Measured on this cell's own flat garment (again after each new look): its rendered
        colours and mask area."""
        if self._perception is None:
            obs, _ = self.flat_view(measure=False)
            self._perception = GarmentPerception.measure(
                obs.rgb, self.true_coverage_mask(self._flat_data().flexvert_xpos)
            )
        return self._perception

    def lay_flat(self, pose=None) -> None:
        """The flat shirt, collar towards the top of the image: centred, or rotated by theta about
        its centre and shifted by (dx, dy) for pose = (dx, dy, theta)."""
        self._reset_data(self.data)
        if pose is not None:
            dx, dy, theta = (float(x) for x in np.asarray(pose, np.float64).reshape(3))
            rest = self.mesh.vertices
            c, s = np.cos(theta), np.sin(theta)
            centre = rest.mean(0)
            moved = (rest - centre) @ np.array([[c, s], [-s, c]]) + centre + [dx, dy]
            q = self.data.qpos.reshape(-1, 3)  # vertex i's (x, y, z) slide joints
            q[:, :2] = moved - rest
            mujoco.mj_forward(self.model, self.data)
        self._grasped = []
        self._gripper_closed = False
        self._skipped_time = 0.0
        self._warnings = self._warning_count()

    def _reset_data(self, data: mujoco.MjData) -> None:
        mujoco.mj_resetData(self.model, data)
        data.eq_active[:] = 0
        data.mocap_pos[0] = STOW_POSITION
        mujoco.mj_forward(self.model, data)

    def _flat_data(self) -> mujoco.MjData:
        if getattr(self, "_flat", None) is None:
            self._flat = mujoco.MjData(self.model)
            self._reset_data(self._flat)
        return self._flat

    def flat_view(self, measure: bool = True) -> tuple[Observation, SimState]:
        """The centred flat shirt as the camera sees it, and its state; the cell is not disturbed."""
        flat = self._flat_data()
        rgb, depth = self.render(flat)
        obs = self._observation(rgb, depth, flat, self.perception if measure else None)
        return obs, self._state(flat.flexvert_xpos.copy(), depth)

    def observe(self) -> Observation:
        rgb, depth = self.render()
        return self._observation(rgb, depth, self.data, self.perception)

    def _observation(self, rgb, depth, data, perception) -> Observation:
        return Observation(
            rgb=rgb,
            depth=depth,
            camera=self._camera,
            perception=perception,
            tool_position=data.mocap_pos[0].copy(),
            tool_quaternion=TOP_DOWN.copy(),
            gripper_closed=self._gripper_closed if data is self.data else False,
            time=self.time if data is self.data else 0.0,
        )

    def move_tool(self, position, speed: float | None = None, acceleration: float | None = None) -> None:
        target = np.asarray(position, dtype=np.float64)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError(f"position={position!r}: expected three finite world coordinates (m)")
        tool = self.config.tool
        vmax = tool.speed if speed is None else float(speed)
        amax = tool.acceleration if acceleration is None else float(acceleration)
        if not (np.isfinite(vmax) and vmax > 0 and np.isfinite(amax) and amax > 0):
            raise ValueError(f"speed={speed!r}, acceleration={acceleration!r}: expected finite values > 0")
        start = self.data.mocap_pos[0].copy()
        dist = float(np.linalg.norm(target - start))
        if dist == 0.0:
            return
        duration, profile = _trapezoid(dist, vmax, amax)
        if not self._grasped:
            # Nothing held and the tool has no collision geometry: the cloth only needs to keep
            # settling for the motion's duration, and once at rest it stays at rest.
            self._skipped_time += max(0.0, duration - self._run_until_rest(duration))
            self.data.mocap_pos[0] = target
            mujoco.mj_kinematics(self.model, self.data)  # so the render shows the tool where it is
            return
        dt = self.model.opt.timestep
        n = max(1, int(np.ceil(duration / dt)))
        for i in range(1, n + 1):
            self.data.mocap_pos[0] = start + (target - start) * profile(min(i * dt, duration)) / dist
            self._step()

    def close_gripper(self, layer_depth: float | None = None) -> int:
        """Grasp the cloth vertices under the jaws: within the grasp radius, at or above the tip.

        A vertex centre lies one radius below the surface it shows; the jaws take those down to
        `layer_depth` further (default one radius plus `tool.grasp_depth`: the next layer down sits
        two radii lower), so a tip lowered onto the surface takes the top layer and a tip pushed
        down takes every layer.
        """
        if self._grasped:
            return len(self._grasped)
        tip = self.data.mocap_pos[0].copy()
        pos = self.data.flexvert_xpos
        candidates = self.grasp_ids(tip, pos, layer_depth)
        for slot, v in zip(self._slots, candidates):
            self.model.eq_obj2id[slot] = self._vert_body[v]
            self.model.eq_data[slot, 0:3] = pos[v] - tip  # anchor in the tool frame (no rotation)
            self.model.eq_data[slot, 3:6] = 0.0  # at the vertex
            self.data.eq_active[slot] = 1
        self._grasped = [int(v) for v in candidates]
        self._gripper_closed = True
        return len(self._grasped)

    def grasp_ids(self, tip, vertices, layer_depth: float | None = None) -> np.ndarray:
        """The jaws at `tip` take the vertices within the grasp radius (horizontally), from 1 cm
        above the surface they touch down to `layer_depth` below it (default one radius plus
        `tool.grasp_depth`), nearest first, at most the grasp pool's size. At the surface (the
        default depth) with `tool.pinch_relief` > 0 they take nothing from flat cloth: under the
        relief in height within the radius, and no vertex of the outline among those taken (within
        `tool.edge_catch_radius`, if set)."""
        r = self.config.garment.radius
        depth = r + self.config.tool.grasp_depth if layer_depth is None else float(layer_depth)
        tip = np.asarray(tip, np.float64)
        horiz = np.linalg.norm(vertices[:, :2] - tip[:2], axis=1)
        z = vertices[:, 2]
        under = horiz <= self.config.tool.grasp_radius
        ok = under & (z >= tip[2] - depth - r) & (z <= tip[2] + 2 * r + 0.01)
        ids = np.flatnonzero(ok)
        t = self.config.tool
        if layer_depth is None and t.pinch_relief > 0:  # the ORACLE asks this for every visible vertex: only then
            catch = t.grasp_radius if t.edge_catch_radius is None else t.edge_catch_radius
            edge_caught = (self._hem[ids] & (horiz[ids] <= catch)).any()
            if not edge_caught and (not under.any() or np.ptp(z[under]) < t.pinch_relief):
                return np.zeros(0, np.int64)  # a pinch at the surface slides over flat cloth away from its edge
        return ids[np.argsort(horiz[ids], kind="stable")][: len(self._slots)]

    @property
    def rest_vertices(self) -> np.ndarray:
        return self.mesh.vertices.copy()

    @property
    def cloth_radius(self) -> float:
        return self.config.garment.radius

    def open_gripper(self) -> None:
        self.data.eq_active[self._slots] = 0
        self._grasped = []
        self._gripper_closed = False

    def stow(self) -> None:
        self.move_tool(STOW_POSITION)

    def settle(self) -> None:
        self._run_until_rest(self.config.physics.settle_timeout)

    # ---- simulation --------------------------------------------------------------------------
    def _warning_count(self) -> int:
        return int(sum(self.data.warning[i].number for i in range(len(self.data.warning))))

    def _step(self) -> None:
        mujoco.mj_step(self.model, self.data)
        self._check_stable()
        if self._grasped and self.config.tool.grasp_strength > 0:
            self._check_grasp()

    def _check_grasp(self) -> None:
        """A pinch holds grasp_strength per vertex it holds: past that total the cloth slips out
        (the jaws stay closed, on nothing). Only pulls count: jaws pressing the held cloth down
        onto the mat or a layer below (a fold's lowering) push it with their faces and cannot pull
        it out."""
        d = self.data
        rows = np.flatnonzero(d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        # Every equality is a grasp connect: 3 rows, world x, y, z of (tool anchor - vertex). Its
        # force on the vertex is minus the row force, so a vertex pushed down has a positive z row.
        force = d.efc_force[rows].copy()
        is_z = np.zeros(len(rows), bool)
        is_z[2::3] = True
        force[is_z] = np.minimum(force[is_z], 0.0)
        squared = np.zeros(self.model.neq)
        np.add.at(squared, d.efc_id[rows], force**2)
        load = float(np.sqrt(squared[self._slots]).sum())
        if load > self.config.tool.grasp_strength * len(self._grasped):
            self.data.eq_active[self._slots] = 0
            self._grasped = []
            self.grasp_slips += 1

    def _check_stable(self) -> None:
        pos = self.data.flexvert_xpos
        vel = self.data.qvel
        problem = None
        if self._warning_count() != self._warnings:
            problem = "MuJoCo reported a numerical warning (bad acceleration or constraint)"
        elif not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            problem = "non-finite vertex position or velocity"
        elif pos[:, 2].min() < -self.config.physics.sink_tolerance:
            problem = f"cloth sank {-pos[:, 2].min():.3f} m through the mat"
        elif np.abs(vel).max() > self.config.physics.max_vertex_speed:
            problem = f"vertex speed {np.abs(vel).max():.1f} m/s"
        if problem is not None:
            t = self.time
            self.instabilities += 1
            self.lay_flat()
            raise SimulationUnstable(
                f"simulation unstable at t={t:.3f} s: {problem}; the cell was reset to the flat shirt"
            )

    def at_rest(self) -> bool:
        """No vertex moving faster than `rest_speed` at this instant (sufficient, not necessary: see
        `_run_until_rest`)."""
        return float(np.abs(self.data.qvel).max(initial=0.0)) < self.config.physics.rest_speed

    def _run_until_rest(self, max_seconds: float) -> float:
        """Step until the cloth is at rest or `max_seconds` have passed; returns the time stepped.

        At rest: no vertex faster than `rest_speed` now, or none that moved further than
        `rest_speed` x `rest_window` over the last window. The second test is needed because a
        crumpled cloth resting in many self-contacts chatters (measured: instantaneous speeds of
        0.1-0.4 m/s, yet under 3 mm of motion in 0.2 s) and would otherwise be simulated to the
        timeout after every motion — 4x the sim time of a RAND transition.
        """
        phys = self.config.physics
        dt = self.model.opt.timestep
        window = max(1, int(round(phys.rest_window / dt)))
        elapsed, steps = 0.0, 0
        start = self.data.flexvert_xpos.copy()
        while elapsed < max_seconds and not self.at_rest():
            self._step()
            elapsed += dt
            steps += 1
            if steps % window == 0:
                pos = self.data.flexvert_xpos
                if float(np.abs(pos - start).max(initial=0.0)) < phys.rest_speed * window * dt:
                    break
                start = pos.copy()
        return elapsed

    # ---- look-ahead (privileged) --------------------------------------------------------------
    def snapshot(self) -> dict:
        """The whole simulation state, for `restore`: a supervisor may try an action and undo it."""
        return {
            "data": copy.copy(self.data),  # mj_copyData: stepping on from it is bit-identical
            "eq_obj2id": self.model.eq_obj2id.copy(),
            "eq_data": self.model.eq_data.copy(),
            "cell": (
                list(self._grasped),
                self._gripper_closed,
                self._skipped_time,
                self._warnings,
                self.instabilities,
                self.grasp_slips,
            ),
        }

    def restore(self, snap: dict) -> None:
        self.data = copy.copy(snap["data"])
        self.model.eq_obj2id[:] = snap["eq_obj2id"]
        self.model.eq_data[:] = snap["eq_data"]
        grasped, self._gripper_closed, self._skipped_time, self._warnings, self.instabilities, self.grasp_slips = snap[
            "cell"
        ]
        self._grasped = list(grasped)

    # ---- rendering and privileged state ------------------------------------------------------
    def render(self, data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
        """RGB and metric depth from one render pass (colour and depth buffers read together)."""
        if self._gl is None:
            self._open_renderer()
        m = self.model
        self._gl.make_current()
        mujoco.mjv_updateScene(
            m,
            self.data if data is None else data,
            self._vopt,
            None,
            self._vcam,
            mujoco.mjtCatBit.mjCAT_ALL,
            self._scene,
        )
        mujoco.mjr_render(self._viewport, self._scene, self._mjr)
        mujoco.mjr_readPixels(self._rgb_buf, self._depth_buf, self._viewport, self._mjr)
        # OpenGL's rows run bottom-up; its depth buffer holds non-linear [0, 1] values.
        rgb = np.flipud(self._rgb_buf).copy()
        near = m.vis.map.znear * m.stat.extent
        far = m.vis.map.zfar * m.stat.extent
        depth = (near / (1.0 - np.flipud(self._depth_buf) * (1.0 - near / far))).astype(np.float32)
        return rgb, depth

    def _open_renderer(self) -> None:
        _load_triton_llvm_first()
        w, h = self.config.camera.width, self.config.camera.height
        self._gl = mujoco.GLContext(w, h)
        self._gl.make_current()
        self._mjr = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        self._scene = mujoco.MjvScene(self.model, maxgeom=1000)
        self._vopt = mujoco.MjvOption()
        self._vcam = mujoco.MjvCamera()
        self._vcam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._vcam.fixedcamid = self.model.camera("overhead").id
        self._viewport = mujoco.MjrRect(0, 0, w, h)
        self._rgb_buf = np.zeros((h, w, 3), dtype=np.uint8)
        self._depth_buf = np.zeros((h, w), dtype=np.float32)

    def describe(self) -> dict:
        g, p, t = self.config.garment, self.config.physics, self.config.tool
        return {
            "type": "SimCell",
            "cloth vertices": int(self.model.nflexvert),
            "self-collision": "on" if g.selfcollide else "off",
            "shell": f"{1000 * g.thickness:g} mm",
            "cloth-mat friction": p.mat_friction if p.mat_priority > 0 else max(p.mat_friction, g.friction),
            "step": f"{1000 * p.timestep:g} ms",
            "friction cone": p.cone,
            "pinch": f"slips past {t.grasp_strength:g} N per vertex" if t.grasp_strength > 0 else "never slips",
            "jaws' reach below the top layer": f"{1000 * t.grasp_depth:g} mm",
            **(
                {"pinch at the surface": f"needs {1000 * t.pinch_relief:g} mm of relief or the cloth's edge"}
                if t.pinch_relief > 0
                else {}
            ),
        }

    def close(self) -> None:
        if self._gl is not None:
            self._mjr.free()
            self._gl.free()
            self._gl = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    @property
    def vertices(self) -> np.ndarray:
        return self.data.flexvert_xpos.copy()

    @property
    def grasped_vertices(self) -> list[int]:
        return list(self._grasped)

    def true_coverage_mask(self, vertices: np.ndarray | None = None) -> np.ndarray:
        """Pixels covered by the mesh triangles projected through the camera (no occlusion test needed)."""
        px = self._camera.project(self.vertices if vertices is None else vertices)
        mask = np.zeros((self.config.camera.height, self.config.camera.width), np.uint8)
        tris = np.round(px[self.mesh.triangles] * 8).astype(np.int32)  # 3 bits of sub-pixel precision
        for tri in tris:  # one at a time: fillPoly's even-odd rule would cancel overlapping layers
            cv2.fillConvexPoly(mask, tri, 1, lineType=cv2.LINE_8, shift=3)
        return mask.astype(bool)

    def privileged(self, depth: np.ndarray | None = None) -> SimState:
        return self._state(self.vertices, self.render()[1] if depth is None else depth)

    def _state(self, verts: np.ndarray, depth: np.ndarray) -> SimState:
        ids = self.mesh.keypoints
        kp = verts[[ids[k] for k in KEYPOINT_NAMES]]
        pixels = self._camera.project(kp)
        # Visible when the surface seen at its pixel is the vertex's own (one radius above its
        # centre), not a layer lying on it (three radii above): the threshold is halfway.
        visible = self._camera.visible(kp, depth, 2 * self.config.garment.radius)
        return SimState(
            vertices=verts,
            keypoint_ids=dict(ids),
            keypoint_pixels=pixels,
            keypoint_visible=visible,
            true_coverage_px=int(self.true_coverage_mask(verts).sum()),
        )

    def self_intersections(self) -> int:
        """Mesh edges that pass through a triangle they do not belong to: cloth that went through
        itself. Real cloth cannot; such a state is interlocked and no pick-and-place undoes it."""
        pos, tris, edges = self.data.flexvert_xpos, self.mesh.triangles, self._edges
        a, e1, e2 = pos[tris[:, 0]], pos[tris[:, 1]] - pos[tris[:, 0]], pos[tris[:, 2]] - pos[tris[:, 0]]
        p, d = pos[edges[:, 0]], pos[edges[:, 1]] - pos[edges[:, 0]]
        # Moller-Trumbore for every (edge, triangle) pair: the segment p + s d meets the triangle.
        h = np.cross(d[:, None], e2[None])
        det = (e1[None] * h).sum(-1)
        inv = np.divide(1.0, det, out=np.zeros_like(det), where=np.abs(det) > 1e-12)
        off = p[:, None] - a[None]
        u = inv * (off * h).sum(-1)
        q = np.cross(off, e1[None])
        v = inv * (d[:, None] * q).sum(-1)
        s = inv * (e2[None] * q).sum(-1)
        hit = (inv != 0) & (u > 0) & (v > 0) & (u + v < 1) & (s > 0) & (s < 1)
        return int((hit & ~self._edge_in_triangle).sum())


def _load_triton_llvm_first() -> None:
    """Mesa's llvmpipe (the EGL renderer) and Triton (which torch imports with torchvision) each
    bring their own LLVM: loading Triton's after an EGL context exists segfaults (measured with
    torch 2.14.1 and Mesa on Debian 12), the other order works. So where Triton is installed, a
    process loads it (~0.2 s) before its first render; a learned policy can then load its model."""
    if importlib.util.find_spec("triton") is not None:
        try:
            import triton._C.libtriton  # noqa: F401
        except Exception:  # noqa: BLE001 - a broken Triton is torch's concern, not the renderer's
            pass


def _trapezoid(dist: float, vmax: float, amax: float):
    """Duration and s(t) of a rest-to-rest trapezoidal (or triangular) velocity profile."""
    t_acc = vmax / amax
    if amax * t_acc * t_acc >= dist:  # never reaches vmax: triangular
        t_acc = float(np.sqrt(dist / amax))
        vmax = amax * t_acc
    d_acc = 0.5 * amax * t_acc * t_acc
    t_flat = (dist - 2 * d_acc) / vmax
    duration = 2 * t_acc + t_flat

    def s(t: float) -> float:
        if t < t_acc:
            return 0.5 * amax * t * t
        if t < t_acc + t_flat:
            return d_acc + vmax * (t - t_acc)
        td = duration - t
        return dist - 0.5 * amax * td * td

    return duration, s
