# `defnet generate --config generation_sim_v5.yaml`: the generator with keep_folds_visible, no fold lands on
# or covers a corner folded in (defnet_core/data/generate.py, _draw_fold), as it made data/sim_v5
# (BENCHMARKS.md, "The generator's third correction"; its model is not the shipped one).
keep_folds_visible: true
