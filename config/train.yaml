# Training settings of `defnet train vae|flownet|picknet|apm|all` and `defnet build-lsr`
# (defnet_core/train/config.py). This file holds the project's settings, what the shipped default
# model is trained with; a `--config FILE` of the same layout is merged over it (a section's keys
# replace these, `model` / `augment` / `roadmap` mappings merge key by key), and the flags
# (--epochs, --batch-size, --lr, --device, --workers, --seed, --val-fraction) win over both.
# Fields left out take the dataclass defaults, the reference hyperparameters (FabricFlowNet, LSR-v2, DeFNet).

# The held-out episodes, one choice for the whole model folder: every part selects its checkpoint on
# them and quality.py measures on them. Never the evaluation goals.
split:
  val_fraction: 0.1
  seed: 0

# Epochs: what the shipped default model was trained with on 2 CPU cores (models/default/README.md);
# the references train longer (60+), which a GPU affords.
vae:                     # FPM VAE, eq. combine_loss with LSR-v2's adaptive margin
  epochs: 20
  batch_size: 32
  lr: 1.0e-3             # DeFNet: 1e-3 decaying to 1e-5
  lr_final: 1.0e-5
  weight_decay: 0.0
  seed: 2                # chosen among seeds 0 / 1 / 2 on the validation split (BENCHMARKS.md, "Where the
                         # plan-length figure stands"): the only seed of the three meeting every held-out target
  margin_step: 0.1       # LSR-v2: +0.1 every 5 epochs while action / no-action distances overlap
  margin_every_epochs: 5
  margin_tail_percentile: 5.0
  model:
    image_size: 64
    latent_dim: 16
    widths: [16, 32, 64, 128]
    fc_dim: 256
    max_height_m: 0.05
    # 0.01, not 1: the reconstruction term is 0.5 * SSE of heights normalised by max_height_m, and one
    # towel layer is only 0.16 of that scale; at beta 1 the KL term blurred the decoded sub-goals
    # (pilot 2: IoU 0.64 against the true masks after 15 epochs; beta 0.02: 0.74 after 6)
    beta: 0.01
    alpha: 100.0         # DeFNet's gamma

flownet:                 # FAM FlowNet, masked end-point error (FabricFlowNet: Adam 1e-3, wd 1e-4, batch 32)
  epochs: 30
  batch_size: 32
  lr: 1.0e-3
  weight_decay: 1.0e-4
  seed: 0
  model:
    image_size: 200      # the observation's size (workspace.yaml image_size_px)
    widths: [8, 16, 32, 64, 128]
    batch_norm: true
    max_height_m: 0.05
  augment:               # FabricFlowNet: p = 0.9, +-5 deg, +-5 px
    probability: 0.9
    max_rotation_deg: 5.0
    max_shift_px: 5.0
    dihedral: false      # true: also a random quarter turn and mirror; worse on the validation goals (BENCHMARKS.md)
  # a quarter of the training goals through the VAE, as the policy's decoded sub-goals are
  # (train/flownet.py): trained on observed goals alone, FlowNet's place at the pick was 24.6 px off
  # for a decoded goal; 0.25 rather than 0.5 on the validation goals (BENCHMARKS.md)
  decoded_goal_probability: 0.25
  decoded_goal: reconstruction  # node: the goal's nearest roadmap node decoded instead; worse on the validation goals (BENCHMARKS.md)

picknet:                 # FAM PickNet on ground-truth flow, BCE (FabricFlowNet: Adam 1e-4)
  epochs: 45
  batch_size: 32
  lr: 1.0e-4
  weight_decay: 0.0
  seed: 0
  model:
    image_size: 200
    grid_size: 20
    channels: 32
    target_sigma_cells: 2.0
    flow_scale_px: 20.0
  augment:
    probability: 0.0     # off

apm:                     # LSR-V2 baseline's APM on the frozen VAE's latents
  epochs: 200
  batch_size: 32
  lr: 1.0e-3
  weight_decay: 0.0
  seed: 0
  model:
    latent_dim: 16       # must be the VAE's
    hidden: [256, 256]
    dropout: 0.1
    image_size: 200      # the pixels the actions are recorded in

lsr:                     # `defnet build-lsr`
  batch_size: 64         # encoding batch
  roadmap:
    c_max: 80            # DeFNet's
    tau_bounds: [0.0, 100.0]  # "plans" tries cuts from the lowest merge up to min(this, the highest merge)
    tau: null            # null: tuned (tau_search)
    # "plans": the cut whose roadmap plans the validation episodes' fold counts best (lsr.py). LSR-v2's
    # "edges" objective took the finest cut within c_max on our data: 1114 nodes, plan length right
    # for 42 % of the held-out pairs; the "plans" cut of the same latents: 77 % (pilot 2, RESULTS.md)
    tau_search: plans
    tau_candidates: 48
    min_edge_weight: 1
    min_cluster_size: 1
