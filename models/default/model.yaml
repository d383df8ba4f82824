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
  command: defnet train vae --data /work/data/sim_v2 --out /work/scratch/s29/vs2 --seed 2
  trained_utc: '2026-12-22T02:33:44+00:00'
  data: {folder: /work/data/sim_v2, fingerprint: 'sha256:2f680162142b5943', transitions: 3908, episodes: 864, train_episodes: 777,
    val_episodes: 87, train_samples: 3492, val_samples: 416}
  config:
    epochs: 20
    batch_size: 32
    lr: 0.001
    lr_final: 1.0e-05
    weight_decay: 0.0
    seed: 2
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
  best_epoch: 18
  wall_time_s: 1497.58
  wall_time_per_epoch_s: 74.879
  device: cpu
  processes: 1
  host: {cpu: AMD EPYC, threads: 2, torch: 2.13.0+cpu}
  validation: {loss: 4.037893753785354, recon: 3.181599708703848, kl: 49.18363776573768, action: 0.0036445769409720716}
apm:
  file: apm.pt
  command: defnet train apm --data /work/data/sim_v2 --out /work/scratch/s29/vs2
  trained_utc: '2026-12-22T02:35:16+00:00'
  data: {folder: /work/data/sim_v2, fingerprint: 'sha256:2f680162142b5943+vae-sha256:2843a82e4ff15e5f', transitions: 3908,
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
  best_epoch: 100
  wall_time_s: 27.85
  wall_time_per_epoch_s: 0.139
  device: cpu
  processes: 1
  host: {cpu: AMD EPYC, threads: 2, torch: 2.13.0+cpu}
  validation: {loss: 0.002148665823579694, pick_error_px: 8.942890974191519, place_error_px: 6.49943102323092}
lsr:
  file: lsr.npz
  command: defnet build-lsr --data /work/data/sim_v5 --model /work/scratch/s29/vs2
  built_utc: '2026-12-22T03:32:19+00:00'
  data: {folder: /work/data/sim_v5, fingerprint: 'sha256:67568c1a99a9137c+vae-sha256:2843a82e4ff15e5f', transitions: 3492,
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
  tau: 0.6789190732412019
  nodes: 463
  edges: 573
  components: 1
  val_plan_length_right: 0.9086538461538461
  wall_time_s: 17.51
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
