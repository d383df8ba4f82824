split: {val_fraction: 0.1, seed: 0}
flownet:
  file: flownet.pt
  command: defnet train flownet --data /work/data/sim_v1 --out /work/data/model_v2
  trained_utc: '2026-12-14T07:58:00+00:00'
  data: {folder: /work/data/sim_v1, fingerprint: 'sha256:0f1b0dc81742024d+vae-sha256:d04a2757e109bc48', transitions: 4213,
    episodes: 864, train_episodes: 777, val_episodes: 87, train_samples: 1884, val_samples: 220}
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
    augment: {probability: 0.9, max_rotation_deg: 5.0, max_shift_px: 5.0}
    decoded_goal_probability: 0.5
  epochs: 30
  best_epoch: 26
  wall_time_s: 1392.87
  wall_time_per_epoch_s: 46.429
  device: cpu
  processes: 1
  validation: {loss: 3.3533308722756128}
vae:
  file: vae.pt
  command: defnet train vae --data /work/data/sim_v1 --out /work/data/default_model
  trained_utc: '2026-12-14T05:43:10+00:00'
  data: {folder: /work/data/sim_v1, fingerprint: 'sha256:0f1b0dc81742024d', transitions: 4213, episodes: 864, train_episodes: 777,
    val_episodes: 87, train_samples: 3771, val_samples: 442}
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
  best_epoch: 20
  wall_time_s: 1722.15
  wall_time_per_epoch_s: 86.108
  device: cpu
  processes: 1
  validation: {loss: 4.099162619577814, recon: 3.2065685280847336, kl: 50.106660523565644, action: 0.003915274937160954}
apm:
  file: apm.pt
  command: defnet train apm --data /work/data/sim_v1 --out /work/data/default_model
  trained_utc: '2026-12-14T05:44:39+00:00'
  data: {folder: /work/data/sim_v1, fingerprint: 'sha256:0f1b0dc81742024d+vae-sha256:d04a2757e109bc48', transitions: 4213,
    episodes: 864, train_episodes: 777, val_episodes: 87, train_samples: 1884, val_samples: 220}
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
  best_epoch: 132
  wall_time_s: 31.86
  wall_time_per_epoch_s: 0.159
  device: cpu
  processes: 1
  validation: {loss: 0.0026403040794486347, pick_error_px: 9.540567606145686, place_error_px: 7.464925783330744}
lsr:
  file: lsr.npz
  command: defnet build-lsr --data /work/data/sim_v1 --model /work/data/default_model
  built_utc: '2026-12-14T05:44:59+00:00'
  data: {folder: /work/data/sim_v1, fingerprint: 'sha256:0f1b0dc81742024d+vae-sha256:d04a2757e109bc48', transitions: 3771,
    action_pairs: 1884}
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
  tau: 0.7156315826745573
  nodes: 595
  edges: 676
  components: 1
  val_plan_length_right: 0.8363636363636363
  wall_time_s: 16.28
picknet:
  file: picknet.pt
  command: defnet train picknet --data /work/data/sim_v1 --out /work/data/default_model --epochs 45 --resume
  trained_utc: '2026-12-14T05:58:09+00:00'
  data: {folder: /work/data/sim_v1, fingerprint: 'sha256:0f1b0dc81742024d', transitions: 4213, episodes: 864, train_episodes: 777,
    val_episodes: 87, train_samples: 1884, val_samples: 220}
  config:
    epochs: 45
    batch_size: 32
    lr: 0.0001
    lr_final: null
    weight_decay: 0.0
    seed: 0
    workers: 0
    device: cpu
    model: {image_size: 200, grid_size: 20, channels: 32, target_sigma_cells: 2.0, flow_scale_px: 20.0}
    augment: {probability: 0.0, max_rotation_deg: 5.0, max_shift_px: 5.0}
  epochs: 45
  best_epoch: 43
  wall_time_s: 1336.98
  wall_time_per_epoch_s: 29.711
  device: cpu
  processes: 1
  validation: {loss: 0.1139738299629905, pick_error_px: 9.784717178344726}
