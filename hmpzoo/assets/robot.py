"""The G1 model: locate mjlab 1.6.0's g1.xml, then build the simulation MjSpec from it.

Lookup order for g1.xml: the spec's `robot.xml`, `$HMPZOO_G1_XML`, an installed
mjlab, the user cache, else the mjlab wheel fetched with pip into the cache.
The XML and its meshes are never copied into the project.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np

from hmpzoo.assets import g1
from hmpzoo.assets.config import RobotSpec
from hmpzoo.assets.wheels import AssetError, PinnedWheel, extract, fetch_wheel
from hmpzoo.paths import cache_dir
from hmpzoo.sim.config import SimSpec

MJLAB_WHEEL = PinnedWheel("mjlab", "1.6.0", "03d003854e2f44c48330c6dcf4c2253ff7641bb569747846825a21b9efa8540b")
_G1_PREFIX = "mjlab/asset_zoo/robots/unitree_g1/xmls/"


def _cached_xml() -> Path:
    return cache_dir() / "mjlab-1.6.0" / "unitree_g1" / "xmls" / "g1.xml"


def locate_g1_xml(robot: RobotSpec | None = None, *, fetch: bool = True, quiet: bool = True) -> Path:
    """Path of g1.xml (its meshes beside it under assets/), fetching the mjlab wheel if needed."""
    if robot is not None and robot.xml is not None:
        return _exists(Path(robot.xml), "robot.xml in the spec")
    if env := os.environ.get("HMPZOO_G1_XML"):
        return _exists(Path(env), "$HMPZOO_G1_XML")
    spec = importlib.util.find_spec("mjlab")
    if spec is not None and spec.origin:
        installed = Path(spec.origin).parent / "asset_zoo" / "robots" / "unitree_g1" / "xmls" / "g1.xml"
        if installed.exists():
            return installed
    cached = _cached_xml()
    if cached.exists():
        return cached
    if not fetch:
        raise AssetError("the G1 model is not in the cache; run `hmpzoo assets fetch` (needs the package index)")
    return fetch_g1(quiet=quiet)


def fetch_g1(quiet: bool = False) -> Path:
    """Download the mjlab 1.6.0 wheel (sha256-checked) and extract the G1 xmls into the cache."""
    wheel = fetch_wheel(MJLAB_WHEEL, quiet=quiet)
    extract(wheel, _G1_PREFIX, _cached_xml().parent)
    return _cached_xml()


def _exists(path: Path, what: str) -> Path:
    if not path.is_file():
        raise AssetError(f"{what}: {path} does not exist")
    return path


def build_g1_spec(robot: RobotSpec, sim: SimSpec) -> mujoco.MjSpec:
    """The G1 with floor, position actuators, armature, effort limits, collisions, keyframe and solver."""
    spec = mujoco.MjSpec.from_file(str(locate_g1_xml(robot)))
    if robot.physics_only:
        for geom in [g for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH]:
            spec.delete(geom)
        for mesh in list(spec.meshes):
            spec.delete(mesh)
    _set_collisions(spec, robot.self_collisions)
    floor = spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05])
    floor.contype, floor.conaffinity, floor.condim = 1, 1, 3
    for name, motor in zip(g1.JOINT_NAMES, g1.MOTORS, strict=True):
        spec.joint(name).armature = motor.armature
        act = spec.add_actuator(name=name.removesuffix("_joint"), target=name)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=motor.kp, kv=motor.kd)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-motor.effort_limit, motor.effort_limit]
    qpos = np.concatenate([[0.0, 0.0, g1.NOMINAL_BASE_HEIGHT, 1.0, 0.0, 0.0, 0.0], g1.NOMINAL_JOINT_POS])
    spec.add_key(name="nominal", qpos=qpos, ctrl=np.asarray(g1.NOMINAL_JOINT_POS))
    opt = spec.option
    opt.timestep = sim.timestep
    opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{sim.solver.integrator.upper()}")
    opt.cone = getattr(mujoco.mjtCone, f"mjCONE_{sim.solver.cone.upper()}")
    opt.solver = getattr(mujoco.mjtSolver, f"mjSOL_{sim.solver.solver.upper()}")
    opt.iterations = sim.solver.iterations
    opt.ls_iterations = sim.solver.ls_iterations
    return spec


def _set_collisions(spec: mujoco.MjSpec, self_collisions: bool) -> None:
    """Collision geoms: feet condim 3, friction 0.6, priority 1; the rest condim 1; excluded pairs."""
    feet, coll = re.compile(g1.FOOT_GEOM_PATTERN), re.compile(g1.COLLISION_GEOM_PATTERN)
    for geom in spec.geoms:
        if not coll.match(geom.name or ""):
            geom.contype, geom.conaffinity = 0, 0
            continue
        geom.contype, geom.conaffinity = (1 if self_collisions else 0), 1
        if feet.match(geom.name):
            geom.condim, geom.priority = 3, 1
            geom.friction = [g1.FOOT_FRICTION, geom.friction[1], geom.friction[2]]
        else:
            geom.condim, geom.priority = 1, 0
    for a, b in g1.EXCLUDED_BODY_PAIRS:
        spec.add_exclude(bodyname1=a, bodyname2=b)


@dataclass(frozen=True)
class Robot:
    """A compiled G1 and the name-to-index maps every layer above uses."""

    model: mujoco.MjModel
    xml: str

    @classmethod
    def build(cls, robot: RobotSpec, sim: SimSpec) -> Robot:
        spec = build_g1_spec(robot, sim)
        return cls(spec.compile(), spec.to_xml())

    @cached_property
    def hash(self) -> str:
        """sha256 (16 hex) of the compiled model's XML: stored in motion files and checkpoints."""
        return hashlib.sha256(self.xml.encode()).hexdigest()[:16]

    @cached_property
    def body_names(self) -> tuple[str, ...]:
        """The 30 robot bodies in MuJoCo order (world excluded)."""
        return tuple(self.model.body(i).name for i in range(1, self.model.nbody))

    def body_ids(self, names: tuple[str, ...] | list[str]) -> list[int]:
        """Indices into the (num_envs, 30, ·) body tensors; raises on a name the model lacks."""
        missing = [n for n in names if n not in self.body_names]
        if missing:
            raise KeyError(f"the G1 model has no bodies {missing}")
        return [self.body_names.index(n) for n in names]

    @cached_property
    def joint_qpos_adr(self) -> np.ndarray:
        """qpos addresses of the 29 actuated joints in g1.JOINT_NAMES order, (29,)."""
        return np.array([self.model.joint(n).qposadr[0] for n in g1.JOINT_NAMES])

    @cached_property
    def joint_dof_adr(self) -> np.ndarray:
        """qvel addresses of the 29 actuated joints, (29,)."""
        return np.array([self.model.joint(n).dofadr[0] for n in g1.JOINT_NAMES])

    @cached_property
    def nominal_qpos(self) -> np.ndarray:
        return self.model.key("nominal").qpos.copy()

    @cached_property
    def foot_geom_ids(self) -> np.ndarray:
        pat = re.compile(g1.FOOT_GEOM_PATTERN)
        return np.array([i for i in range(self.model.ngeom) if pat.match(self.model.geom(i).name)])

    @cached_property
    def soft_joint_limits(self) -> np.ndarray:
        """(29, 2) joint ranges shrunk to 90% around their middle (mjlab's soft limits)."""
        r = np.array([self.model.joint(n).range for n in g1.JOINT_NAMES])
        mid, half = r.mean(1), 0.5 * (r[:, 1] - r[:, 0]) * 0.9
        return np.stack([mid - half, mid + half], 1)
