split: {val_fraction: 0.1, seed: 0}
picknet:
  file: picknet.pt
  command: defnet train picknet --data /work/data/sim_v2 --out /work/data/model_v4
  trained_utc: '2026-12-14T11:04:43+00:00'
  data: {folder: /work/data/sim_v2, fingerprint: 'sha256:08859693e7be9dfc', transitions: 3908, episodes: 864, train_episodes: 777,
    val_episodes: 87, train_samples: 1744, val_samples: 208}
  config:
    epochs: 45
    batch_size: 32
    lr: 0.0001
    lr_final: null
    weight_decay: 0.0
    seed: 0
    workers: 0
    device: cpu
    model: {image_size: 200, grid_size: 20, channels: 32, target_sigma_cells: 2.0, flow_scale_px: 20.0, peak_window_cells: 2}
    augment: {probability: 0.0, max_rotation_deg: 5.0, max_shift_px: 5.0}
  epochs: 45
  best_epoch: 45
  wall_time_s: 1067.55
  wall_time_per_epoch_s: 23.723
  device: cpu
  processes: 1
  validation: {loss: 0.11556517619353074, pick_error_px: 9.408582540658804}
vae:
  file: vae.pt
  command: defnet train vae --data /work/data/sim_v2 --out /work/data/model_v4
  trained_utc: '2026-12-14T11:07:22+00:00'
  data: {folder: /work/data/sim_v2, fingerprint: 'sha256:08859693e7be9dfc', transitions: 3908, episodes: 864, train_episodes: 777,
    val_episodes: 87, train_samples: 3492, val_samples: 416}
  config:
    epochs: 20
    batch_size: 32
    lr: 0.001
    lr_final: 1.0e-05
    weight_decay: 0.0
    seed: 0
    workers: 0
    device: cpu
    model:
      image_size: 64
      latent_dim: 16
      widths: [16, 32, 64, 128]
      fc_dim: 256
      max_height_m: 0.05
      beta: 0.01
      alpha: 100.0
    margin_step: 0.1
    margin_every_epochs: 5
    margin_tail_percentile: 5.0
  epochs: 20
  best_epoch: 19
  wall_time_s: 1255.74
  wall_time_per_epoch_s: 62.787
  device: cpu
  processes: 1
  validation: {loss: 4.131783962249756, recon: 3.2891818835185123, kl: 47.080253014197716, action: 0.003717996287517823}
apm:
  file: apm.pt
  command: defnet train apm --data /work/data/sim_v2 --out /work/data/model_v4
  trained_utc: '2026-12-14T11:08:26+00:00'
  data: {folder: /work/data/sim_v2, fingerprint: 'sha256:08859693e7be9dfc+vae-sha256:1e3ea7768e39a74b', transitions: 3908,
    episodes: 864, train_episodes: 777, val_episodes: 87, train_samples: 1744, val_samples: 208}
  config:
    epochs: 200
    batch_size: 32
    lr: 0.001
    lr_final: null
    weight_decay: 0.0
    seed: 0
    workers: 0
    device: cpu
    model:
      latent_dim: 16
      hidden: [256, 256]
      dropout: 0.1
      image_size: 200
  epochs: 200
  best_epoch: 177
  wall_time_s: 22.08
  wall_time_per_epoch_s: 0.11
  device: cpu
  processes: 1
  validation: {loss: 0.0020925060380250216, pick_error_px: 8.352780562180738, place_error_px: 6.771446007948655}
lsr:
  file: lsr.npz
  command: defnet build-lsr --data /work/data/sim_v5 --model /work/scratch/s25/c1
  built_utc: '2026-12-21T15:48:36+00:00'
  data: {folder: /work/data/sim_v5, fingerprint: 'sha256:67568c1a99a9137c+vae-sha256:1e3ea7768e39a74b', transitions: 3492,
    action_pairs: 1744}
  config:
    roadmap:
      c_max: 80
      tau_bounds: [0.0, 100.0]
      tau: null
      min_edge_weight: 1
      min_cluster_size: 1
      tau_search: plans
      tau_candidates: 48
    batch_size: 64
    device: cpu
  tau: 0.6123242486528732
  nodes: 521
  edges: 631
  components: 1
  val_plan_length_right: 0.8990384615384616
  wall_time_s: 27.67
flownet:
  file: flownet.pt
  command: defnet train flownet --data /work/data/sim_v2 --out /work/data/model_v16 --config /work/data/flownet_p25.yaml
  trained_utc: '2026-12-15T03:10:09+00:00'
  data: {folder: /work/data/sim_v2, fingerprint: 'sha256:08859693e7be9dfc+vae-sha256:1e3ea7768e39a74b', transitions: 3908,
    episodes: 864, train_episodes: 777, val_episodes: 87, train_samples: 1744, val_samples: 208}
  config:
    epochs: 30
    batch_size: 32
    lr: 0.001
    lr_final: null
    weight_decay: 0.0001
    seed: 0
    workers: 0
    device: cpu
    model:
      image_size: 200
      widths: [8, 16, 32, 64, 128]
      batch_norm: true
      max_height_m: 0.05
    augment: {probability: 0.9, max_rotation_deg: 5.0, max_shift_px: 5.0, dihedral: false}
    decoded_goal_probability: 0.25
    decoded_goal: reconstruction
    motion_weight_px: 0.0
  epochs: 30
  best_epoch: 27
  wall_time_s: 991.08
  wall_time_per_epoch_s: 33.036
  device: cpu
  processes: 1
  validation: {loss: 2.929129490485558}
