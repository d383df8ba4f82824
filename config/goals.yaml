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

  opposite_corners_in:
    tier: 2
    description: two opposite corners folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
  adjacent_corners_in:
    tier: 2
    description: two corners of one side folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
  double_triangle:
    tier: 2
    description: a diagonal triangle folded in half again
    folds:
      - {pick: [0.0, 0.0], place: [1.0, 1.0]}
      - {pick: [1.0, 0.0], place: [0.0, 1.0]}

  three_corners_in:
    tier: 3
    description: three corners folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
  three_corners_in_left:
    tier: 3
    description: three corners folded onto the centre, the -x side first
    folds:
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
  triangle_corners_in:
    tier: 3
    description: a diagonal triangle whose two free corners are folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [1.0, 1.0]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}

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
