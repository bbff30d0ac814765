#!/usr/bin/env bash
# Every committed table, page and plot, made again from the committed result CSVs (no run,
# no training). The other scripts here end by calling it. Run from the repository root.
set -euo pipefail
board() { reactvla-bench leaderboard "$@" >/dev/null; }
# has POLICY FILE...: whether the result files hold rows of POLICY (a pass still training
# has none of some methods yet, and compare needs both)
has() { local policy=$1; shift; cut -d, -f2 "$@" | grep -x "$policy" >/dev/null; }
cd leaderboards
board fetchreach_sb3.csv --format md --out fetchreach_sb3.md
board libero_smoke.csv --table libero --format md --out libero_smoke.md
board roboimi_reference.csv --table roboimi --format md --out roboimi_reference.md
board roboimi_reference.csv --table roboimi --format latex --out roboimi_reference.tex
board roboimi_reference.csv --table roboimi --format html --out roboimi_reference.html \
  --plot roboimi_reference.png
board roboimi_reference.csv roboimi_reactvla_*.csv --table roboimi --format md \
  --out roboimi_reactvla.md
board roboimi_reactvla_*.csv --table runs --format md --out roboimi_reactvla_runs.md
# the reproduction: ReactVLA, ACT and Diffusion Policy on the same demos and budget, beside
# the reference points
reproduction="roboimi_reactvla_small.csv roboimi_baselines.csv roboimi_reference.csv"
for format in md latex html; do
  board $reproduction --table roboimi --format $format \
    --out roboimi_reproduction.${format/latex/tex}
done
board $reproduction --table roboimi --plot roboimi_reproduction.png
# every entry with its normalised return and its return relative to the scripted expert
board $reproduction --table runs --format md --out roboimi_reproduction_runs.md
# RoboIMI v1: the reference points, with the normalised return beside the reward
for format in md latex html; do
  board roboimi_v1_reference.csv --table roboimi-v1 --format $format \
    --out roboimi_v1_reference.${format/latex/tex}
done
board roboimi_v1_reference.csv --table runs --format md --out roboimi_v1_reference_runs.md
board roboimi_v1_reference.csv --table terms --format md --out roboimi_v1_reference_terms.md
# the reactivity benchmark: score against simulated latency per executor
for name in reactivity_scripted libero_reactivity reactivity_learned; do
  [ -f $name.csv ] || continue
  board $name.csv --table reactivity --format md --out $name.md --plot $name.png
  board $name.csv --table reactivity --format html --out $name.html
done
# the reproduction (reproduction_lowdim.sh, reproduction_image.sh): per method and task the
# reward, success and latency with 95% intervals, each method's training seeds pooled; one
# row per checkpoint; and the paired statistics of ReactVLA against each baseline
lowdim_tables() (  # the tables of one pass of reproduction_lowdim.sh, in its folder
  cd "$1"
  lowdim="reproduction_lowdim_PegSocket.csv reproduction_lowdim_Transfer.csv"
  [ -f reproduction_lowdim_Transfer.csv ] || exit 0
  board $lowdim --pool-seeds --table roboimi-v1 --format md --intervals \
    --out reproduction_lowdim.md
  board $lowdim --table runs --format md --intervals --out reproduction_lowdim_runs.md
  for b in act diffusion; do
    has "$b" $lowdim || continue
    # the rows without policy overrides: each method as its configuration samples
    reactvla-bench compare $lowdim --a 'reactvla@*reactvla-state-s*' --b "$b@*$b-state-s*" \
      --a-kwargs --b-kwargs --out "reproduction_lowdim_reactvla_vs_$b.md" >/dev/null
  done
  # Diffusion Policy as its reference samples (reproduction_lowdim_ddpm.sh: 100 DDPM steps)
  if grep -q 'sampler"": ""ddpm' $lowdim; then
    reactvla-bench compare $lowdim --a 'reactvla@*reactvla-state-s*' \
      --b 'diffusion@*diffusion-state-s*' --a-kwargs --b-kwargs sampler=ddpm \
      inference_steps=100 --out reproduction_lowdim_reactvla_vs_diffusion_ddpm100.md >/dev/null
  fi
  if [ -f reactivity_lowdim.csv ]; then
    board reactivity_lowdim.csv --table reactivity --format md --out reactivity_lowdim.md \
      --plot reactivity_lowdim.png
    board reactivity_lowdim.csv --table reactivity --format html --out reactivity_lowdim.html
  fi
)
lowdim_tables .
lowdim_tables sizing_3000  # the first pass, 3000 steps a training
if [ -f reproduction_image.csv ]; then
  board reproduction_image.csv --table roboimi-v1 --format md --intervals \
    --out reproduction_image.md
  board reproduction_image.csv --table runs --format md --intervals \
    --out reproduction_image_runs.md
  for b in act diffusion; do
    has "$b" reproduction_image.csv || continue
    reactvla-bench compare reproduction_image.csv --a reactvla --b "$b" \
      --out "reproduction_image_reactvla_vs_$b.md" >/dev/null
  done
fi
# training seed 0 trained again (reproduction_lowdim_seed0.sh): the test rows of its selected
# snapshots, Diffusion Policy with both samplers, and ReactVLA against each of the two
retrained="reproduction_lowdim_s0_retrained_PegSocket.csv reproduction_lowdim_s0_retrained_Transfer.csv"
if [ -f reproduction_lowdim_s0_retrained_Transfer.csv ]; then
  board $retrained --table runs --format md --intervals --out reproduction_lowdim_s0_retrained_runs.md
  reactvla-bench compare $retrained --a reactvla --b diffusion --a-kwargs --b-kwargs \
    --out reproduction_lowdim_s0_retrained_reactvla_vs_diffusion.md >/dev/null
  if grep -q 'sampler"": ""ddpm' $retrained; then
    reactvla-bench compare $retrained --a reactvla --b diffusion --a-kwargs --b-kwargs \
      sampler=ddpm inference_steps=100 \
      --out reproduction_lowdim_s0_retrained_reactvla_vs_diffusion_ddpm100.md >/dev/null
    reactvla-bench compare $retrained --a diffusion --b diffusion --a-kwargs sampler=ddpm \
      inference_steps=100 --b-kwargs \
      --out reproduction_lowdim_s0_retrained_diffusion_ddpm100_vs_ddim10.md >/dev/null
  fi
fi
