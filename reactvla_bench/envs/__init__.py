"""Environments of reactvla-bench, registered with Gymnasium when ``reactvla_bench`` is imported."""
