"""The learning layer: features, the encoder-decoder, the BD / Sparse / Sparse+TD targets, training
and its config, checkpoints, and the learned heuristic (the CNN run under a chosen backend)."""
