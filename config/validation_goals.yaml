# Validation goals: one for each evaluation goal (goals.yaml), of the same kind and tier, whose goal
# state is none of the evaluation goals' states. Most are the evaluation goal mirrored across the
# towel's t axis (s -> 1 - s, "_mirrored"). Where that mirror folds the same state again (two corners
# of one side, three corners, all four: the same corners in another order) or the same image with the
# layers stacked the other way (the double triangle), the goal is flipped across the s axis instead
# (t -> 1 - t, "_flipped"), and all four corners, which every symmetry of the square maps onto
# themselves, go to points 0.05 short of the centre ("_short"). test/sim_bridge/test_goals.py checks
# that no validation goal's ideal fold result lies on an evaluation goal's.
# What they are for: choosing the policy's own settings by closed-loop runs,
# `defnet eval --goals config/validation_goals.yaml --seed 1 --methods defnet`, so the evaluation
# goals are never used to choose anything (issue #4: reported, not tuned on the eval goals).
# Same format as goals.yaml.
format: 1
goals:
  corner_in_mirrored:
    tier: 1
    description: one corner folded onto the centre, mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
  diagonal_triangle_mirrored:
    tier: 1
    description: one corner folded onto the opposite corner (a triangle), mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 0.0], place: [0.0, 1.0]}
  corner_to_edge_mirrored:
    tier: 1
    description: one corner folded onto the middle of the far edge, mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 0.0], place: [0.5, 1.0]}
  opposite_corners_in_mirrored:
    tier: 2
    description: two opposite corners folded onto the centre, mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
  adjacent_corners_in_flipped:
    tier: 2
    description: two corners of one side folded onto the centre, flipped (t -> 1 - t)
    folds:
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
  double_triangle_flipped:
    tier: 2
    description: a diagonal triangle folded in half again, flipped (t -> 1 - t)
    folds:
      - {pick: [0.0, 1.0], place: [1.0, 0.0]}
      - {pick: [1.0, 1.0], place: [0.0, 0.0]}
  three_corners_in_flipped:
    tier: 3
    description: three corners folded onto the centre, flipped (t -> 1 - t)
    folds:
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
  three_corners_in_left_flipped:
    tier: 3
    description: three corners folded onto the centre, the -x side first, flipped (t -> 1 - t)
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
  triangle_corners_in_mirrored:
    tier: 3
    description: a diagonal triangle whose two free corners are folded onto the centre, mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 0.0], place: [0.0, 1.0]}
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
  all_corners_in_short:
    tier: 4
    description: all four corners folded to 0.05 short of the centre
    folds:
      - {pick: [0.0, 0.0], place: [0.45, 0.45]}
      - {pick: [1.0, 0.0], place: [0.55, 0.45]}
      - {pick: [1.0, 1.0], place: [0.55, 0.55]}
      - {pick: [0.0, 1.0], place: [0.45, 0.55]}
  all_corners_in_crosswise_short:
    tier: 4
    description: all four corners folded to 0.05 short of the centre, opposite corners in turn
    folds:
      - {pick: [0.0, 0.0], place: [0.45, 0.45]}
      - {pick: [1.0, 1.0], place: [0.55, 0.55]}
      - {pick: [1.0, 0.0], place: [0.55, 0.45]}
      - {pick: [0.0, 1.0], place: [0.45, 0.55]}
