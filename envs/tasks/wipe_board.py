"""Wipe Board: "Clean the whiteboard thoroughly."

Scene (robot at the origin facing +x): a whiteboard (mocap) standing in front of the robot, taller and
wider than one arm covers from a fixed stance: its lower row is below hip height (squat) and its outer
columns need the waist twist. The board is covered by a grid of "ink" patches (``ROWS x COLS``); each patch
is a thin dark plate sitting proud of the board on a slide joint with friction, so pressing the gripper
(or anything else of the robot) against it pushes it flush with the board, where it stays. The wiped
coverage is therefore part of the physical state (qpos), the same in C MuJoCo and MJX, and the camera
sees the board getting clean.

Reset randomises the board position (distance, lateral offset, height).
Success: wiped coverage (fraction of patches pushed in by more than ``WIPED``) >= ``COVERAGE``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.tasks import props
from envs.tasks.base import Task, body_id, mocap_id, register_task

ROWS, COLS = 3, 5
BOARD_HALF = (0.01, 0.3, 0.23)  # board panel half extents (x thickness, y width, z height)
BOARD_Z = 0.75  # board centre height (body origin on the floor)
PROUD = 0.012  # how far an unwiped patch stands off the board
WIPED = 0.007
COVERAGE = 0.9
INK = (0.15, 0.2, 0.55, 1.0)


def cell_centres():
    """(ROWS*COLS, 2) patch centres (y, z) in the board frame, row-major from the top row, left first."""
    hy, hz = BOARD_HALF[1], BOARD_HALF[2]
    ys = (np.arange(COLS) + 0.5) / COLS * 2 * hy - hy
    zs = BOARD_Z + hz - (np.arange(ROWS) + 0.5) / ROWS * 2 * hz
    return np.array([(y, z) for z in zs for y in ys[::-1]], np.float32)


@register_task
class WipeBoard(Task):
    name = "wipe_board"
    prompt = "Clean the whiteboard thoroughly."
    episode_seconds = 16.0

    board_x = (0.40, 0.44)
    board_y = (-0.04, 0.04)
    board_dz = (-0.03, 0.03)

    def build_scene(self, spec) -> None:
        b = spec.worldbody.add_body(name="board", pos=[0.42, 0.0, 0.0], mocap=True)
        hx, hy, hz = BOARD_HALF
        props.box(b, "board_panel", (hx, hy, hz), (hx, 0, BOARD_Z), props.WHITE)
        props.box(b, "board_frame_top", (hx + 0.005, hy + 0.02, 0.015), (hx, 0, BOARD_Z + hz + 0.015), props.GREY)
        props.box(b, "board_frame_bot", (hx + 0.005, hy + 0.02, 0.015), (hx, 0, BOARD_Z - hz - 0.015), props.GREY)
        for s in (1, -1):
            props.box(b, f"board_post{'lr'[s < 0]}", (0.015, 0.015, (BOARD_Z + hz) / 2),
                      (hx + 0.03, s * (hy + 0.01), (BOARD_Z + hz) / 2), props.GREY, collide=False)
        cy = hy / COLS * 0.94
        cz = hz / ROWS * 0.94
        for i, (y, z) in enumerate(cell_centres()):
            c = props.slide_body(b, f"ink{i}", (0.0, float(y), float(z)), (1.0, 0.0, 0.0), (0.0, PROUD),
                                 damping=5.0, armature=0.01)
            g = props.box(c, f"ink{i}_geom", (PROUD / 2, cy, cz), (-PROUD / 2, 0, 0), INK, mass=0.02)
            # patches touch only the robot (robot geoms have contype 2): never the board or each other
            g.contype, g.conaffinity = 0, 2

    def setup(self, model) -> None:
        import mujoco

        self.board_mocap = mocap_id(model, "board")
        self.board_body = body_id(model, "board")
        adr = []
        for i in range(ROWS * COLS):
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"ink{i}_slide")
            adr.append(int(model.jnt_qposadr[j]))
        self.ink_qpos = np.array(adr)
        self.cells = cell_centres()

    def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
        k = jax.random.split(rng, 3)
        bx, by = props.uniform(k[0], self.board_x), props.uniform(k[1], self.board_y)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.board_mocap, bx, by,
                                                  props.uniform(k[2], self.board_dz))
        qpos = qpos.at[self.ink_qpos].set(0.0)
        return qpos, mocap_pos, mocap_quat, {}

    def wiped(self, data):
        """(ROWS*COLS,) bool: which patches have been wiped."""
        return jnp.asarray(data.qpos)[self.ink_qpos] > WIPED

    def coverage(self, data):
        return jnp.mean(self.wiped(data).astype(jnp.float32))

    def success(self, sim, data, info):
        return self.coverage(data) >= COVERAGE

    def staged_success(self, sim, qpos, mocap_pos, info):
        """A goal configuration (for tests): every ink patch pushed flush. Returns qpos."""
        return qpos.at[self.ink_qpos].set(PROUD)

    def privileged(self, sim, data, info) -> dict:
        board = jnp.asarray(data.mocap_pos[self.board_mocap])
        cells = jnp.asarray(self.cells)
        # world positions of the patch centres on the board surface
        centres = jnp.stack([jnp.full((ROWS * COLS,), board[0]), board[1] + cells[:, 0], board[2] + cells[:, 1]], -1)
        return {
            **props.robot_sites(sim, data),
            "board_pos": board,
            "cell_centres": centres,
            "wiped": self.wiped(data),
            "coverage": self.coverage(data),
        }
