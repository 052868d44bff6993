"""The simulation model on rough ground: `build_sim_model`'s robot and PD actuators over a height field."""

from __future__ import annotations

import mujoco
import numpy as np

from holodata.core.robot import RobotSpec, sim_spec

HFIELD = "terrain"
BASE_PLANE = "floor"


def build_terrain_model(spec: RobotSpec, timestep: float, cell: float, half_extent: float,
                        max_height: float) -> mujoco.MjModel:
    """The G1 sim model with a square height field of side 2·half_extent m on a `cell` m grid, and a plane
    beneath it for anything that leaves the field.

    Heights are per environment (`set_terrain`); `max_height` (m) is the elevation range the field can hold.
    """
    mj = sim_spec(spec, timestep=timestep, floor=False)
    n = int(round(2 * half_extent / cell)) + 1
    hf = mj.add_hfield()
    hf.name = HFIELD
    hf.nrow = n
    hf.ncol = n
    # size = (x half-extent, y half-extent, elevation z for data = 1, base thickness below 0).
    hf.size = np.array([half_extent, half_extent, max(max_height, 1e-3), 0.05])
    hf.userdata = [0.0] * (n * n)
    field = mj.worldbody.add_geom()
    field.name = HFIELD
    field.type = mujoco.mjtGeom.mjGEOM_HFIELD
    field.hfieldname = HFIELD
    field.contype = 1
    field.conaffinity = 1
    plane = mj.worldbody.add_geom()
    plane.name = BASE_PLANE
    plane.type = mujoco.mjtGeom.mjGEOM_PLANE
    plane.size = np.array([0.0, 0.0, 0.05])
    plane.contype = 1
    plane.conaffinity = 1
    return mj.compile()


def set_terrain(model: mujoco.MjModel, rng: np.random.Generator, amplitude: float,
                center_xy: np.ndarray) -> None:
    """Draw uniform cell heights in [−amplitude/2, +amplitude/2] m around z = 0, centred under `center_xy`.

    Heights are drawn on a 2-cell grid and repeated, so bumps are about twice the cell wide (single-cell
    spikes would mostly catch the foot's collision spheres between cells). The base plane sits 1 cm below the
    field's lowest level.
    """
    h = model.hfield(HFIELD)
    g = model.geom(HFIELD)
    nrow, ncol = int(h.nrow[0]), int(h.ncol[0])
    coarse = rng.random(((nrow + 1) // 2, (ncol + 1) // 2))
    heights = np.repeat(np.repeat(coarse, 2, axis=0), 2, axis=1)[:nrow, :ncol]
    elevation = float(h.size[2])
    scale = min(amplitude / elevation, 1.0)
    start = int(model.hfield_adr[h.id])
    model.hfield_data[start:start + nrow * ncol] = (heights * scale).ravel()
    g.pos[:] = (center_xy[0], center_xy[1], -0.5 * scale * elevation)
    model.geom(BASE_PLANE).pos[2] = -0.5 * scale * elevation - 0.01
