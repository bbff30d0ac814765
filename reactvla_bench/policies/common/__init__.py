"""Plumbing the learned policies share: normalisation, checkpoints, the training loop, the
vision backbone and the observation-to-batch conversion. A policy differs in its model and
loss, not in these."""
