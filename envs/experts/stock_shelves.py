"""Scripted Stock Shelves expert (left gripper): take the drink from the side table and stand it on the
upper board, then take the vegetable and squat to put it on the lower board.

Memoryless: the phase is read from the world state (which item is already in place, what is held, where
the hand is).

Both items are taken from straight above with the jaws squared to the box (the pointing stays
``POINT``, so the fingertips reach ~2.5 cm below the grasp site and the palm stays behind the box):
the hand first rises above the item, waits there until it is within ``ALIGN_TOL`` horizontally, then
comes down at most ``DESCEND_STEP`` per query. Coming in along the pointing direction (the former
approach), a hand 3-5 cm off sideways put a fingertip on the carton's top edge and tipped it over (13 of
20 resets). The item is then carried and placed by controlling the *item's* measured height (the site
target is shifted by the item's offset from the site, so slip in the jaws is absorbed) and released once
it rests on the board (placed by lowering until contact).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.experts import wholebody as wb
from envs.tasks.stock_shelves import DRINK_HALF, SHELF_HALF, VEG_HALF

SIDE = "left"
HAND = (0.40, 0.15)  # heading-frame offset of the item from the pelvis while picking
# ... picking the vegetable: 2 cm closer (from 0.427 m away the low hand, near the arm's reach, stalled 2.5 cm off the cube
# with a fingertip resting on its top, or limit-cycled 3-5 cm around it for seconds). N=100: seed 1000 93 -> 95, seed
# 2000 85 -> 88 (0.37 instead, with the older settings: the fingers then caught under the upper board's front edge)
VEG_HAND = (0.38, 0.145)
HAND_PLACE = (0.48, 0.15)  # ... of the drop point while placing

RAISE_XY = (0.22, 0.22)  # heading-frame hand waypoint behind the table's near edge (left hand)
RETRACT_XY = (0.22, 0.25)  # heading-frame hand waypoint in front of the shelf unit after a release
CARRY_HEIGHT = 0.77  # pelvis height while carrying the drink (the hand reaches the upper board)
# ... while picking it: 3 cm lower (at 0.77 the descending hand stalled 2-5 cm above the grasp point, at the arm's
# reach below the pelvis, and the fingers came to rest on the carton; N=100 seed 1000 78 -> 88, seed 2000 79 -> 81)
DRINK_PICK_HEIGHT = 0.74
# heading-frame hand position while walking (mirrored for the left hand): close in front of the body (at
# 0.32 m reach the hand, turning from the side table, swept into the shelf unit's side wall)
CARRY_XY = (0.27, -0.18)
# gripper pointing (heading frame) while picking, carrying and placing: 27 deg below the horizontal. At
# wb.FWD_DOWN (37 deg) the wrist pitch sat at the tokenizer range's limit for the hand high in front and the
# carried carton stayed 3-5 cm below the upper board's height; the palm still stays behind the box
POINT = (0.9, 0.0, -0.45)
# ... while carrying and placing the drink: 17 deg below the horizontal. At 27 deg the hand held high in front (IK
# 2-2.5 cm short at 0.10-0.14 m above the pelvis, 0.3 m ahead) left the carton, slipping down in the jaws, hanging
# 1-4 cm under the entry height in front of the upper board until it fell (7 of 10 drink failures, seed 1000). Drink
# on the board at 11.2 s: seed 1000 90 -> 99, seed 2000 89 -> 93 of 100; success N=100: 88 -> 92, 81 -> 84. (A
# stronger ``reach`` correction while placing it, 0.5 instead of 0.3, helped less: drink 94, 92.)
DRINK_PLACE_POINT = (0.95, 0.0, -0.3)
# proportional correction of ``reach`` near the goal: at 0.6 the hand held over the item limit-cycled
# +-2-3 cm; at 0.3 it settles to ~1.5 cm in ~1.5 s (placing without it, the carton stayed too low)
BOOST = 0.3
PLACE_BOOST = 0.3
# the hand comes down from the hover point once this close horizontally, and, once below half the hover
# height, keeps descending while within the second value; the vegetable (a cube, 3 cm clearance a side)
# does not tip like the tall carton: looser there, and it closes from further off (it waited ~1 s at 2.8 cm)
DRINK_ALIGN = (0.015, 0.035)
VEG_ALIGN = (0.03, 0.045)
VEG_CLOSE_AT = 0.035
# ... and within this of its centre's height (at 3 cm the jaws closed on the cube's top 1-2 cm and it slid out on the
# way to the shelf). N=100: seed 1000 95 -> 98, seed 2000 88 -> 89
VEG_CLOSE_Z = 0.02
VEG_BOOST = BOOST
ENGAGED_WALK_TOL = 0.12  # the base re-walks only past this error once the hand is near the item
DESCEND_STEP = 0.03  # per query
PLACE_IN = 0.09  # drop point behind the board's centre (6 cm inside its front edge)
PLACE_LEFT = 0.20  # ... and left of its centre (toward the side table: a shorter walk; 6 cm from the side wall)
HOVER_STEP = 0.06  # per query, moving over to the hover point
# hover above the grasp point (2 cm under the carton's centre; its top 6 cm above, fingertips 2.6 below the site). At
# 0.14 the hand, swinging over at 2-4 cm under the hover point, caught the carton's top with a fingertip and knocked it
# over (3 of 100 resets, seed 2000); the drink stands on the board at 11.2 s: seed 1000 99 -> 98, seed 2000 93 -> 99,
# but ~0.4 s later; success N=100: seed 1000 98 -> 93, seed 2000 89 -> 94
DRINK_HOVER = 0.16
VEG_HOVER = 0.09
DRINK_GRASP_DZ = -0.02  # grasp-site target relative to the drink's centre (lower = more clearance when placing)
PLACE_CLEAR = 0.03  # the held item's bottom is carried this far above the board while moving over it
ENTRY_AIM = 0.02
PLACE_STEP = 0.03  # lowering onto the board: item target at most this far below its height, per query
RETRACT_ABOVE = 0.12  # the open hand rises this far above the placed carton's centre before pulling out
# the vegetable comes down to its entry point in front of the lower board at most this far a query: in one go
# (while the robot squats) the cube overshot the entry point ~3.5 cm toward the board and ~5 cm below it, landed
# on the board's front edge and was pushed out of the jaws (20 of 100 fell to the floor there). (Entry 7 cm
# instead of 4 cm in front of the board: worse, N=100 seed 1000 56 -> 40.) 3 cm a query instead of 4: N=100
# seed 1000 65 -> 68, seed 2000 65 -> 67 (2 cm: 65, 67). Entry 3 cm in front of the board instead of 4 (with
# 3 cm a query): 69, 70; 2 cm: 75, 75; 1 cm: 78, 79.
# (0 and -1 cm: 78, 78 at seed 1000. Also tried at N=100, not kept (seed 1000 / 2000, against the settings of the
# time): the placing hand's IK target relative to the pelvis height expected 8 steps ahead (81 vs 78; 82 vs 88);
# the vegetable first over a point 6 cm in front of the board, then straight down, then in (9: it overshot the entry
# height by 5-8 cm and fell); 4 cm in front of the board while its top is above the upper board's bottom (90, 84 vs
# 92, 84); turning at 1 rad/s (89, 75 vs 88, 81); pushing a stalled hand sideways over the cube (81, 76 vs 92, 84).)
VEG_ENTRY_BACK = 0.01
VEG_ENTRY_STEP = 0.03
VEG_ENGAGE = (0.22, 0.725)  # see ``_place``
RESTING = 0.012  # release once the item's centre is within this of resting on the board


def _raise(obs, pick, table_h, clear):
    """The hanging hand starts below the side table's top, under its near edge: reaching straight for the
    item drove it into the edge (it stalled ~20 cm short). First lift it, behind the edge, above the top."""
    wp = wb.point_in_heading(obs, RAISE_XY, table_h + clear)
    q = wb.reach(obs, SIDE, wp, pick.height, pick.waist, wb.heading_dir(obs, *wb.FWD), jnp.asarray(wb.FINGERS_Y),
                 boost=BOOST)
    return wb.with_arm(pick, SIDE, q, 1.0)


def _pick(obs, item, item_quat, hover, grasp_dz, height, align_tol=0.015, align_tol_low=0.035, close_at=0.03,
          boost=BOOST, hand=HAND, close_z=0.03):
    yaw_p = wb.facing(obs, item[:2], -0.35)
    yaw_item = 2.0 * jnp.arctan2(item_quat[3], item_quat[0])
    p = item + jnp.array([0.0, 0.0, grasp_dz])
    pick, _ = wb.grasp(obs, SIDE, p, wb.spot_for(item[:2], yaw_p, hand), yaw_p, obj_yaw=yaw_item, approach=0.0,
                       close_at=close_at, close_z=close_z, hover=hover, boost=boost, align_tol=align_tol,
                       align_tol_low=align_tol_low, engaged_walk_tol=ENGAGED_WALK_TOL, descend_step=DESCEND_STEP,
                       rise_first=True, hover_step=HOVER_STEP, height=height, point=POINT)
    site = obs["privileged"][f"grasp_{SIDE}"]
    table_h = obs["privileged"]["table_height"]
    arrived = jnp.linalg.norm(pick.vx) + jnp.linalg.norm(pick.vy) + jnp.linalg.norm(pick.wz) < 1e-6
    low = (site[2] < table_h + 0.04) & (jnp.linalg.norm(site[:2] - item[:2]) > 0.09)
    # walking with the hand already above the table (coming back from the shelf), it stays up (lowered to the
    # rest pose it then had to come up again behind the table's edge: ~1 s)
    up = ~arrived & (site[2] > table_h + 0.02)
    return wb.select((arrived & low) | up, _raise(obs, pick, table_h, 0.1), pick)


def _place(obs, item, shelf, place_xy, board_h, half, carry_z, height, entry_back=0.04, entry_step=None, point=POINT,
           engage=None):
    """Holding ``item``: lift it straight up to ``carry_z`` (item centre), walk to the shelf with the hand close
    in front, bring the item in front of the board at its entry height (board + half + PLACE_CLEAR), over the
    drop point, then lower it until it rests on the board and open."""
    site = obs["privileged"][f"grasp_{SIDE}"]
    off = site - item  # the site relative to the held item (absorbs slip in the jaws)
    spot = wb.spot_for(place_xy, 0.0, HAND_PLACE)
    vx, vy, wz, e_pos, e_yaw = wb.base_to(obs, spot, 0.0)
    front = shelf[0] - SHELF_HALF[0]
    rest_z = board_h + half
    entry_z = rest_z + PLACE_CLEAR
    # in the unit at the target board's level (the vegetable, carried above the upper board, swung past the
    # front while coming down to the lower board's entry, was taken for inside, moved in over the upper
    # board and pushed the drink off)
    in_shelf = (site[0] > front - 0.03) & (item[2] < entry_z + 0.12)
    # (aimed ENTRY_AIM above the entry height: the carried item sags 2-4 cm below the target and bobbed
    # under the entry height's tolerance)
    entry_aim = entry_z + ENTRY_AIM
    if entry_step is not None:
        entry_aim = jnp.maximum(entry_aim, item[2] - entry_step)
    entry = jnp.stack([front - entry_back, place_xy[1], entry_aim])
    # (a hysteresis: with the item in the shelf or near the entry point the base counts as arrived up to 12 cm
    # off; at the plain 5 cm the standing pelvis's sway flipped the target between the entry and the carry
    # pose, the hand swung 17 cm sideways and the carton slipped out of the jaws)
    engaged = in_shelf | (jnp.linalg.norm(item[:2] - entry[:2]) < 0.10)
    if engage is not None:
        # ... and, with ``engage`` = (radius, pelvis height), once the item is within the radius of the entry point with
        # the pelvis below that height (squatting: the placing has begun). Arrived at 5 cm, the base drifted past it
        # while the vegetable was still ~14 cm from the entry point, the plan flipped back to walking with the hand at
        # the carry pose and the vegetable, swung up and down 10-15 cm, was flung out of the jaws
        # (N=100: seed 1000 92 -> 93, seed 2000 84 -> 85)
        engaged = engaged | ((jnp.linalg.norm(item[:2] - entry[:2]) < engage[0]) & (wb.current(obs)[1] < engage[1]))
    arrived = jnp.where(engaged, (e_pos < 0.12) & (e_yaw < 0.3), (e_pos < 0.05) & (e_yaw < 0.15))
    # item targets
    lifting = ~arrived & (item[2] < carry_z - 0.03)
    hold = wb.point_in_heading(obs, CARRY_XY if SIDE == "right" else (CARRY_XY[0], -CARRY_XY[1]), carry_z)
    tgt = jnp.where(lifting, jnp.stack([item[0], item[1], carry_z + 0.03]), hold)
    at_entry_z = (item[2] > entry_z - 0.012) & (item[2] < entry_z + 0.03)
    over = jnp.stack([place_xy[0], place_xy[1], entry_z + ENTRY_AIM])
    over_xy = jnp.linalg.norm(item[:2] - place_xy) < 0.03
    lower = jnp.stack([place_xy[0], place_xy[1], jnp.maximum(rest_z - 0.02, item[2] - PLACE_STEP)])
    t_arr = jnp.where(in_shelf | at_entry_z, jnp.where(over_xy & in_shelf, lower, over), entry)
    tgt = jnp.where(arrived, t_arr, tgt)
    site_tgt = tgt + off
    h = jnp.asarray(height, jnp.float32) if height is not None else wb.height_for(site_tgt[2])
    # no proportional boost while holding: with it the hand limit-cycled +-4 cm in height at the board's edge
    q = wb.reach(obs, SIDE, site_tgt, h, jnp.zeros(3), wb.heading_dir(obs, *point), jnp.asarray(wb.FINGERS_Y),
                 boost=PLACE_BOOST)
    # (within 3 cm of the drop point: at 6 cm cartons were let go on the board's front edge and tipped off)
    release = arrived & in_shelf & (item[2] < rest_z + RESTING) & (jnp.linalg.norm(item[:2] - place_xy) < 0.03)
    moving = ~arrived & ~lifting
    base = wb.standing(jnp.where(moving, vx, 0.0), jnp.where(moving, vy, 0.0), jnp.where(moving, wz, 0.0), h)
    return wb.with_arm(base, SIDE, q, jnp.where(release, 1.0, 0.0))


def _retract(obs, plan, shelf, placed):
    """After a release inside the shelf unit the hand stays there; turning to the side table it caught on the
    unit's side wall. Pull it back out (standing still) first; the open jaws still straddle the item just
    placed, so they first rise straight up clear of its top (pulled back at once, a finger knocked the
    standing carton over)."""
    site = obs["privileged"][f"grasp_{SIDE}"]
    # (within the unit's width too: the hand over the side table's far part is past the unit's front in x)
    inside = (site[0] > shelf[0] - SHELF_HALF[0] - 0.04) & (jnp.abs(site[1] - shelf[1]) < SHELF_HALF[1] + 0.04)
    over_item = (jnp.linalg.norm(site[:2] - placed[:2]) < 0.07) & (site[2] < placed[2] + RETRACT_ABOVE)
    # (slowly, <= 4 cm a query, the jaws centred on the carton: rising in one go the hand swayed 5 cm sideways
    # and a finger dragged the carton over)
    wp = jnp.where(over_item, jnp.stack([site[0], placed[1], jnp.minimum(site[2] + 0.04,
                                                                         placed[2] + RETRACT_ABOVE + 0.03)]),
                   wb.point_in_heading(obs, RETRACT_XY, jnp.maximum(site[2] + 0.02, placed[2] + RETRACT_ABOVE)))
    q = wb.reach(obs, SIDE, wp, plan.height, jnp.zeros(3), wb.heading_dir(obs, *wb.FWD), jnp.asarray(wb.FINGERS_Y))
    stand = wb.with_arm(wb.standing(0.0, 0.0, 0.0, plan.height), SIDE, q, 1.0)
    return wb.select(inside, stand, plan)


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    shelf = pr["shelf_pos"]
    table_h = pr["table_height"]
    drink, veg = pr["drink_pos"], pr["veg_pos"]
    place_xy = jnp.stack([shelf[0] - PLACE_IN, shelf[1] + PLACE_LEFT])
    # the drink is carried with its bottom above the upper board's front edge
    drink_plan = wb.select(
        wb.holding(obs, SIDE, drink),
        _place(obs, drink, shelf, place_xy, pr["upper_height"], DRINK_HALF,
               pr["upper_height"] + DRINK_HALF + PLACE_CLEAR, CARRY_HEIGHT, point=DRINK_PLACE_POINT),
        _pick(obs, drink, pr["drink_quat"], DRINK_HOVER, DRINK_GRASP_DZ, DRINK_PICK_HEIGHT, *DRINK_ALIGN))
    # the vegetable: lifted clear of the table (its bottom 3.5 cm above the top; carried 6 cm above it, it
    # came down to the lower board later: 24 vs 20 of 40), then the robot squats in front of the lower board
    veg_plan = wb.select(
        wb.holding(obs, SIDE, veg),
        _place(obs, veg, shelf, place_xy, pr["lower_height"], VEG_HALF[2], table_h + VEG_HALF[2] + 0.035, None,
               VEG_ENTRY_BACK, VEG_ENTRY_STEP, engage=VEG_ENGAGE),
        _pick(obs, veg, pr["veg_quat"], VEG_HOVER, 0.0, None, *VEG_ALIGN, close_at=VEG_CLOSE_AT,
              boost=VEG_BOOST, hand=VEG_HAND, close_z=VEG_CLOSE_Z))
    veg_plan = wb.select(wb.holding(obs, SIDE, veg), veg_plan, _retract(obs, veg_plan, shelf, drink))
    # the phase: the drink is on the upper board (by position, not yet upright: just released it may tilt
    # past the predicate's 25 deg for a moment, and the drink plan then went for it again and knocked it over)
    d = drink - shelf
    placed = (jnp.abs(d[0]) < SHELF_HALF[0]) & (jnp.abs(d[1]) < SHELF_HALF[1]) & (
        drink[2] > pr["upper_height"]) & (drink[2] < pr["upper_height"] + 0.12) & ~wb.holding(obs, SIDE, drink)
    return wb.select(placed, veg_plan, drink_plan)


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
