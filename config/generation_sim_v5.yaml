# `defnet generate --config generation_sim_v5.yaml`: the generator with keep_folds_visible, no fold lands on
# or covers a corner folded in (defnet_core/data/generate.py, _draw_fold), as it made data/sim_v5
# (BENCHMARKS.md, "The generator's third correction"). The shipped model's roadmap is built on it
# (`make default-model`); its VAE, FlowNet, PickNet and APM are trained on data/sim_v2.
keep_folds_visible: true
