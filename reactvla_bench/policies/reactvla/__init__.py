"""ReactVLA (improved Mean Flow on an Attention-Residual transformer). Heavy modules load lazily:
importing this package imports no torch."""
