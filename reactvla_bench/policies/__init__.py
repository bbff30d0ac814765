"""Policies of reactvla-bench: the protocol and one subpackage per policy."""
