"""Our DDPM/DDIM schedule against ``diffusers``' schedulers, configured as Diffusion Policy
configures them (reference: diffusion_policy's ``train_diffusion_unet_hybrid_workspace``
config: 100 training steps, ``squaredcos_cap_v2``, ``fixed_small`` variance, clipped samples,
epsilon prediction; DDIM with ``set_alpha_to_one`` and ``steps_offset`` 0).

    pip install diffusers   # only for this check; the project does not depend on it
    python benchmarks/diffusion_scheduler_parity.py

Prints the largest absolute difference in the betas, the inference timesteps and one update
of each sampler at the first, second, second-to-last and last timestep, for 100 and 10 steps.
"""

from __future__ import annotations

import sys

import torch

from reactvla_bench.policies.diffusion.schedulers import NoiseSchedule


def main() -> int:
    try:
        import diffusers
        from diffusers import DDIMScheduler, DDPMScheduler
    except ImportError:
        print("diffusers is not installed: pip install diffusers", file=sys.stderr)
        return 1
    common = dict(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                  prediction_type="epsilon")
    ours = NoiseSchedule(100, 1.0)
    ddpm = DDPMScheduler(variance_type="fixed_small", **common)
    ddim = DDIMScheduler(set_alpha_to_one=True, steps_offset=0, **common)
    print(f"diffusers {diffusers.__version__}, torch {torch.__version__}")
    print(f"betas: max |diff| {(ddpm.betas.double() - ours.betas).abs().max().item():.1e}")
    generator = torch.Generator().manual_seed(0)
    sample = torch.randn(2, 16, 4, generator=generator)
    eps = 0.5 * torch.randn(2, 16, 4, generator=generator)
    worst = 0.0
    for steps in (100, 10):
        ddpm.set_timesteps(steps)
        ddim.set_timesteps(steps)
        timesteps = ours.inference_timesteps(steps)
        same = timesteps == ddpm.timesteps.tolist() == ddim.timesteps.tolist()
        print(f"{steps} steps: timesteps {timesteps[:2]}..{timesteps[-2:]} equal: {same}")
        ratio = 100 // steps
        for t in timesteps[:2] + timesteps[-2:]:
            reference_ddim = ddim.step(eps, t, sample).prev_sample
            mine_ddim = ours.ddim_step(eps, t, sample, t - ratio)
            reference_ddpm = ddpm.step(eps, t, sample,
                                       generator=torch.Generator().manual_seed(1)).prev_sample
            mine_ddpm = ours.ddpm_step(eps, t, sample, t - ratio,
                                       torch.Generator().manual_seed(1))
            d_ddim = (reference_ddim - mine_ddim).abs().max().item()
            d_ddpm = (reference_ddpm - mine_ddpm).abs().max().item()
            worst = max(worst, d_ddim, d_ddpm)
            print(f"  t={t:3d}: DDIM max |diff| {d_ddim:.1e}, DDPM max |diff| {d_ddpm:.1e}")
    print(f"largest difference {worst:.1e} (float32 arithmetic)")
    return 0 if worst < 1e-4 else 2


if __name__ == "__main__":
    raise SystemExit(main())
