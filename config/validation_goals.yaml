# Validation goals: the evaluation goals (goals.yaml) mirrored across the towel's t axis (s -> 1 - s),
# so each tier has goals of the same kinds whose images differ from the evaluation goals'.
# What they are for: choosing the policy's own settings (the IIM's stops) by closed-loop runs,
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
  adjacent_corners_in_mirrored:
    tier: 2
    description: two corners of one side folded onto the centre, mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
  double_triangle_mirrored:
    tier: 2
    description: a diagonal triangle folded in half again, mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 0.0], place: [0.0, 1.0]}
      - {pick: [0.0, 0.0], place: [1.0, 1.0]}
  three_corners_in_mirrored:
    tier: 3
    description: three corners folded onto the centre, mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
  three_corners_in_left_mirrored:
    tier: 3
    description: three corners folded onto the centre, the -x side first, mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
  triangle_corners_in_mirrored:
    tier: 3
    description: a diagonal triangle whose two free corners are folded onto the centre, mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 0.0], place: [0.0, 1.0]}
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
  all_corners_in_mirrored:
    tier: 4
    description: all four corners folded onto the centre, mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
  all_corners_in_crosswise_mirrored:
    tier: 4
    description: all four corners folded onto the centre, opposite corners in turn, mirrored (s -> 1 - s)
    folds:
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
