"""The simulation model on rough ground: `build_sim_model`'s robot and PD actuators over a height field."""

from __future__ import annotations

import mujoco
import numpy as np

from holodata.core.robot import GROUND_BIT, RobotSpec, sim_spec

HFIELD = "terrain"
BASE_PLANE = "floor"


def build_terrain_model(spec: RobotSpec, timestep: float, cell: float, half_extent: float,
                        max_height: float, collision: str = "full") -> mujoco.MjModel:
    """The G1 sim model with a square height field of side 2·half_extent m on a `cell` m grid, and a plane
    beneath it for anything that leaves the field.

    Heights are per environment (`set_terrain`); `max_height` (m) is the elevation range the field can hold;
    `collision` is `sim_spec`'s.
    """
    mj = sim_spec(spec, timestep=timestep, floor=False, collision=collision)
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
    field.contype = GROUND_BIT
    field.conaffinity = GROUND_BIT
    plane = mj.worldbody.add_geom()
    plane.name = BASE_PLANE
    plane.type = mujoco.mjtGeom.mjGEOM_PLANE
    plane.size = np.array([0.0, 0.0, 0.05])
    plane.contype = GROUND_BIT
    plane.conaffinity = GROUND_BIT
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
    elevation = float(h.size[2])
    scale = min(amplitude / elevation, 1.0)
    coarse = rng.random(((nrow + 1) // 2, (ncol + 1) // 2)) * scale
    start = int(model.hfield_adr[h.id])
    heights = model.hfield_data[start:start + nrow * ncol].reshape(nrow, ncol)
    for i in (0, 1):  # each coarse value fills its 2×2 block (an odd grid's last row and column get one)
        for j in (0, 1):
            block = heights[i::2, j::2]
            block[:] = coarse[:block.shape[0], :block.shape[1]]
    g.pos[:] = (center_xy[0], center_xy[1], -0.5 * scale * elevation)
    model.geom(BASE_PLANE).pos[2] = -0.5 * scale * elevation - 0.01
