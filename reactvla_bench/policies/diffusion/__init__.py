"""Diffusion Policy (Chi et al., 2023, "Diffusion Policy: Visuomotor Policy Learning via
Action Diffusion"): a DDPM over action sequences with a FiLM-conditioned 1-D U-Net."""
