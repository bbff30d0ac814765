"""ACT (Zhao et al., 2023, "Learning Fine-Grained Bimanual Manipulation with Low-Cost
Hardware"): a CVAE over action chunks with a transformer encoder-decoder."""
