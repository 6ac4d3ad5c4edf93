"""Wipe Board: "Clean the whiteboard thoroughly."

Scene (robot at the origin facing +x): a whiteboard (mocap) standing in front of the robot, taller and
wider than one arm covers from a fixed stance: its lower row is below hip height (squat) and its outer
columns need the waist twist. The board is covered by a grid of "ink" patches (``ROWS x COLS``); each patch
is a thin dark plate sitting proud of the board on two slide joints: one normal to the board (pressing
pushes it toward the board, it stays there: no spring) and one along the board's width toward -y, with
friction loss (a hand pressed on the patch and moving across it drags it along; it stays where it is
left). A patch is *wiped* only when it has been both pressed in (``> PRESSED``) and dragged along the
board (``> DRAGGED``), i.e. something pressed on it *while moving across it*, which is what wiping is;
knocking into the board presses patches but rarely also drags them 2 cm the right way. (The session-1
rule, pressed only, was met by random tokens in 3 of 4 episodes.) The wiped coverage is part of the
physical state (qpos), the same in C MuJoCo and MJX, and the camera sees the patches moved.

Reset randomises the board position (distance, lateral offset, height).
Success: wiped coverage (fraction of wiped patches) >= ``COVERAGE``.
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
PROUD = 0.012  # how far an untouched patch stands off the board
PRESS_TRAVEL = 0.008  # normal travel: a pressed patch still stands 4 mm proud, so a wiping hand keeps contact
PRESSED = 0.005  # normal displacement that counts as pressed
PRESS_FRICTION = 0.5  # N: friction loss of the normal slide (edge contacts of a passing hand do not pop it out)
DRAG_TRAVEL = 0.04  # in-plane travel along the board's width, toward -y only (a wiped patch that a wobbling
#                     hand pushes back a little stays wiped; a stray +y push cannot waste travel)
DRAGGED = 0.02  # in-plane displacement that counts as dragged
DRAG_FRICTION = 0.4  # N: friction loss of the in-plane slide (a brush past does not drag a patch far)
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
    episode_seconds = 24.0

    board_x = (0.40, 0.44)
    board_y = (-0.04, 0.04)
    board_dz = (-0.03, 0.03)

    def build_scene(self, spec) -> None:
        b = spec.worldbody.add_body(name="board", pos=[0.42, 0.0, 0.0], mocap=True)
        hx, hy, hz = BOARD_HALF
        # a slippery panel: a hand pressing a patch slides over the board, the patch (friction 1) drags along
        props.box(b, "board_panel", (hx, hy, hz), (hx, 0, BOARD_Z), props.WHITE, friction=(0.1, 0.005, 0.0001))
        props.box(b, "board_frame_top", (hx + 0.005, hy + 0.02, 0.015), (hx, 0, BOARD_Z + hz + 0.015), props.GREY)
        props.box(b, "board_frame_bot", (hx + 0.005, hy + 0.02, 0.015), (hx, 0, BOARD_Z - hz - 0.015), props.GREY)
        for s in (1, -1):
            props.box(b, f"board_post{'lr'[s < 0]}", (0.015, 0.015, (BOARD_Z + hz) / 2),
                      (hx + 0.03, s * (hy + 0.01), (BOARD_Z + hz) / 2), props.GREY, collide=False)
        cy = hy / COLS * 0.94
        cz = hz / ROWS * 0.94
        for i, (y, z) in enumerate(cell_centres()):
            n = props.slide_body(b, f"ink{i}", (0.0, float(y), float(z)), (1.0, 0.0, 0.0), (0.0, PRESS_TRAVEL),
                                 damping=5.0, frictionloss=PRESS_FRICTION, armature=0.01, mass=0.01)
            c = props.slide_body(n, f"ink{i}_drag", (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), (-DRAG_TRAVEL, 0.0),
                                 damping=2.0, frictionloss=DRAG_FRICTION, armature=0.01)
            # hard travel stops and friction loss: with the default soft limit and friction-loss constraints
            # (time constant 0.02 s) a patch pushed past a stop by the hand was not pushed back but crept on,
            # and pressed patches popped out by themselves a few tenths of a second after the hand had left
            # (77 of 105 un-wipe events in a traced batch of 40; 15 of 61 in a batch of 100 after). 0.005 s
            # (MuJoCo clamps it to 2 timesteps) makes the stops and the friction hold
            for body in (n, c):
                for j in body.joints:
                    j.solref_limit = [0.005, 1.0]
                    j.solref_friction = [0.005, 1.0]
            g = props.box(c, f"ink{i}_geom", (PROUD / 2, cy, cz), (-PROUD / 2, 0, 0), INK, mass=0.02)
            # patches touch only the robot (robot geoms have contype 2): never the board or each other
            g.contype, g.conaffinity = 0, 2

    def setup(self, model) -> None:
        import mujoco

        self.board_mocap = mocap_id(model, "board")
        self.board_body = body_id(model, "board")
        def adr(name):
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            return int(model.jnt_qposadr[j])

        self.ink_qpos = np.array([adr(f"ink{i}_slide") for i in range(ROWS * COLS)])  # normal (press)
        self.ink_drag_qpos = np.array([adr(f"ink{i}_drag_slide") for i in range(ROWS * COLS)])  # in-plane
        self.cells = cell_centres()

    def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
        k = jax.random.split(rng, 3)
        bx, by = props.uniform(k[0], self.board_x), props.uniform(k[1], self.board_y)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.board_mocap, bx, by,
                                                  props.uniform(k[2], self.board_dz))
        qpos = qpos.at[self.ink_qpos].set(0.0).at[self.ink_drag_qpos].set(0.0)
        return qpos, mocap_pos, mocap_quat, {}

    def pressed(self, data):
        """(ROWS*COLS,) bool: which patches have been pressed toward the board."""
        return jnp.asarray(data.qpos)[self.ink_qpos] > PRESSED

    def drag(self, data):
        """(ROWS*COLS,) in-plane displacement of each patch along the board's +y (m)."""
        return jnp.asarray(data.qpos)[self.ink_drag_qpos]

    def wiped(self, data):
        """(ROWS*COLS,) bool: which patches have been wiped (pressed in AND dragged along the board)."""
        return self.pressed(data) & (-self.drag(data) > DRAGGED)

    def coverage(self, data):
        return jnp.mean(self.wiped(data).astype(jnp.float32))

    def success(self, sim, data, info):
        return self.coverage(data) >= COVERAGE

    def staged_success(self, sim, qpos, mocap_pos, info):
        """A goal configuration (for tests): every ink patch pressed in and dragged. Returns qpos."""
        return qpos.at[self.ink_qpos].set(PRESS_TRAVEL).at[self.ink_drag_qpos].set(-0.03)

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
            "pressed": self.pressed(data),
            "drag": self.drag(data),
            "coverage": self.coverage(data),
        }
