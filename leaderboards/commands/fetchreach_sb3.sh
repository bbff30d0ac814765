#!/usr/bin/env bash
# gymnasium-robotics through the harness: SAC with HER (Stable-Baselines3, the
# rl-baselines3-zoo FetchReach settings) trained for 20,000 steps on FetchReach-v4, then 100
# evaluation episodes of it and of the random policy. Run from the repository root.
set -euo pipefail
reactvla-bench train --policy sb3 --env FetchReach-v4 --steps 20000 --seed 0 \
  --out ck/fetchreach-sac-her --policy-kwargs algo=SAC
out=leaderboards/fetchreach_sb3.csv
reactvla-bench run --policy sb3 --checkpoint ck/fetchreach-sac-her --env FetchReach-v4 \
  --episodes 100 --out $out
reactvla-bench run --policy random --env FetchReach-v4 --episodes 100 --out $out
bash leaderboards/commands/tables.sh  # the tables, pages and plots
