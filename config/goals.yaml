# The goal library: named fold goals in tiers (a tier-n goal needs n folds).
#
# A goal is a sequence of single-arm folds written in cloth-normalised coordinates (s, t) in [0, 1]^2
# of the flat towel in its start pose: s runs along the towel's side that lies along table +x,
# t along table +y, (0, 0) is the (-x, -y) corner and (0.5, 0.5) the centre.
#   pick:  the material point of the towel that is grasped (the particle nearest (s, t) of the flat
#          towel, wherever it lies when that fold starts);
#   place: where it is put down, as the table position that (s, t) had in the flat start pose
#          (may lie outside [0, 1] to fold beyond the towel, within [-0.5, 1.5]).
# The oracle folder executes the folds in order in the simulator to make the goal state.
#
# Fold families (sim_bridge/goals.py derives them; `defnet goals` lists them). Each fold is of one
# kind, by its pick and place in (s, t), each within 0.1 of the named point:
#   corner_to_centre   a corner onto the centre
#   corner_to_edge     a corner onto the middle of an edge it does not touch
#   corner_to_corner   a corner onto the opposite corner (a triangle)
#   half_fold          an edge's middle onto the opposite edge's middle (with a single-arm grasp
#                      the half's far corners droop: it is not laid flat corner on corner)
#   other              anything else (e.g. a crease's corner folded in)
# The first fold names the goal's family: corners_in, corner_to_edge, triangle or half_fold. A later
# fold of another kind makes it mixed, except a corner onto the centre, which any family may add on
# top of its first fold; a goal that starts with an "other" fold is mixed too.
#
# The goals here are the evaluation goals: every family over tiers 1-4. config/validation_goals.yaml
# holds a disjoint set of the same families for choosing the policy's settings.
# Add your own goals here or in a file of your own (`defnet sim-fold --goals FILE GOAL`).
format: 1
goals:
  corner_in:
    tier: 1
    description: one corner folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
  diagonal_triangle:
    tier: 1
    description: one corner folded onto the opposite corner (a triangle)
    folds:
      - {pick: [0.0, 0.0], place: [1.0, 1.0]}
  corner_to_edge:
    tier: 1
    description: one corner folded onto the middle of the far edge
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 1.0]}
  half_fold:
    tier: 1
    description: the near edge's middle folded onto the far edge's middle (in half)
    folds:
      - {pick: [0.5, 0.0], place: [0.5, 1.0]}

  opposite_corners_in:
    tier: 2
    description: two opposite corners folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
  double_triangle:
    tier: 2
    description: a diagonal triangle folded in half again
    folds:
      - {pick: [0.0, 0.0], place: [1.0, 1.0]}
      - {pick: [1.0, 0.0], place: [0.0, 1.0]}
  quarter_fold:
    tier: 2
    description: a half fold whose strip is folded in half again (grasped at the crease's -x end)
    folds:
      - {pick: [0.5, 0.0], place: [0.5, 1.0]}
      - {pick: [0.0, 0.5], place: [1.0, 0.5]}
  corner_in_then_corner_to_edge:
    tier: 2
    description: the far +x corner folded onto the centre, then the near -x corner onto the far edge's middle
    folds:
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
      - {pick: [0.0, 0.0], place: [0.5, 1.0]}

  three_corners_in:
    tier: 3
    description: three corners folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
  triangle_corners_in:
    tier: 3
    description: a diagonal triangle whose two free corners are folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [1.0, 1.0]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
  quarter_fold_triangle:
    tier: 3
    description: a quarter fold whose outer corner is folded onto the towel's centre (a triangle of the quarter)
    folds:
      - {pick: [0.5, 0.0], place: [0.5, 1.0]}
      - {pick: [0.0, 0.5], place: [1.0, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
  half_fold_crease_corners_in:
    tier: 3
    description: a half fold whose two corners at the crease are folded in, 0.35 along each side
    folds:
      - {pick: [0.5, 0.0], place: [0.5, 1.0]}
      - {pick: [0.0, 0.5], place: [0.35, 0.85]}
      - {pick: [1.0, 0.5], place: [0.65, 0.85]}
  envelope_fold:
    tier: 3
    description: the two near corners folded onto the centre, then the far half folded over them
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.5, 1.0], place: [0.5, 0.0]}

  all_corners_in:
    tier: 4
    description: all four corners folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
  all_corners_in_crosswise:
    tier: 4
    description: all four corners folded onto the centre, opposite corners in turn
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
  envelope_quarter_fold:
    tier: 4
    description: an envelope fold whose strip is folded in half again (grasped at the crease's -x end)
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.5, 1.0], place: [0.5, 0.0]}
      - {pick: [0.0, 0.5], place: [1.0, 0.5]}
