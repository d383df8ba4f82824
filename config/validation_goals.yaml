# Validation goals: for choosing the policy's own settings by closed-loop runs,
# `defnet eval --goals config/validation_goals.yaml --seed 1 --methods defnet`, so that the evaluation
# goals (goals.yaml) are never used to choose anything. Same format, and the same fold families
# (goals.yaml's header) over tiers 1-4.
#
# None of them is an evaluation goal, nor one under any of the square's 8 symmetries (s -> 1 - s,
# t -> 1 - t, both, s <-> t, the anti-diagonal, the quarter turns), nor one with its folds in another
# order, nor a goal whose ideal fold result lies on an evaluation goal's (test/sim_bridge/test_goals.py
# checks all of it). Every single fold of a family is one goal up to those symmetries (a corner onto
# the centre, onto the opposite corner, onto a far edge's middle; a half fold), and so are three or
# four corners onto the centre in any order; where the evaluation goals hold that goal, the validation
# goal of its family stops short ("short_"): 0.08 short of the place (the triangle 0.06 in s and t),
# or the corners 0.05 short of the centre in s and t, within the 0.1 that keeps a fold of its kind.
format: 1
goals:
  short_triangle:
    tier: 1
    description: one corner folded to 0.06 short of the opposite corner in s and t
    folds:
      - {pick: [0.0, 0.0], place: [0.94, 0.94]}
  short_half_fold:
    tier: 1
    description: the near edge's middle folded to 0.08 short of the far edge's middle
    folds:
      - {pick: [0.5, 0.0], place: [0.5, 0.92]}
  short_corner_to_edge:
    tier: 1
    description: one corner folded to 0.08 short of the far edge's middle
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.92]}

  adjacent_corners_in:
    tier: 2
    description: two corners of one side folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
  triangle_corner_in:
    tier: 2
    description: a diagonal triangle, then one of its free corners folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [1.0, 1.0]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
  short_quarter_fold:
    tier: 2
    description: a half fold whose strip is folded to 0.08 short of in half again
    folds:
      - {pick: [0.5, 0.0], place: [0.5, 1.0]}
      - {pick: [0.0, 0.5], place: [0.92, 0.5]}
  corner_to_edge_then_corner_in:
    tier: 2
    description: the near -x corner folded onto the far edge's middle, then the far -x corner onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 1.0]}
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
  half_fold_crease_corner_to_edge:
    tier: 2
    description: a half fold, then the crease's -x corner folded onto the far edge's middle
    folds:
      - {pick: [0.5, 0.0], place: [0.5, 1.0]}
      - {pick: [0.0, 0.5], place: [0.5, 1.0]}

  short_three_corners_in:
    tier: 3
    description: three corners folded to 0.05 short of the centre in s and t
    folds:
      - {pick: [0.0, 0.0], place: [0.45, 0.45]}
      - {pick: [1.0, 0.0], place: [0.55, 0.45]}
      - {pick: [1.0, 1.0], place: [0.55, 0.55]}
  short_triangle_corners_in:
    tier: 3
    description: a diagonal triangle whose two free corners are folded to 0.05 short of the centre in s and t
    folds:
      - {pick: [0.0, 0.0], place: [1.0, 1.0]}
      - {pick: [1.0, 0.0], place: [0.55, 0.45]}
      - {pick: [0.0, 1.0], place: [0.45, 0.55]}
  half_fold_open_corners_in:
    tier: 3
    description: a half fold whose two corners away from the crease are folded in, 0.35 along each side
    folds:
      - {pick: [0.5, 0.0], place: [0.5, 1.0]}
      - {pick: [0.0, 1.0], place: [0.35, 0.65]}
      - {pick: [1.0, 1.0], place: [0.65, 0.65]}

  short_all_corners_in:
    tier: 4
    description: all four corners folded to 0.05 short of the centre in s and t
    folds:
      - {pick: [0.0, 0.0], place: [0.45, 0.45]}
      - {pick: [1.0, 0.0], place: [0.55, 0.45]}
      - {pick: [1.0, 1.0], place: [0.55, 0.55]}
      - {pick: [0.0, 1.0], place: [0.45, 0.55]}
  three_corners_in_half_fold:
    tier: 4
    description: three corners folded onto the centre, then the far half folded over the near one
    folds:
      - {pick: [0.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
      - {pick: [0.5, 1.0], place: [0.5, 0.0]}
  triangle_all_corners_in:
    tier: 4
    description: a diagonal triangle whose three corners are folded onto the centre
    folds:
      - {pick: [0.0, 0.0], place: [1.0, 1.0]}
      - {pick: [1.0, 0.0], place: [0.5, 0.5]}
      - {pick: [0.0, 1.0], place: [0.5, 0.5]}
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
