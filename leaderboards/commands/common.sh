# Shell helpers of the commands here, sourced by them (not run on its own).
# selected RUN: the snapshot that benchmarks/learning_curves.py selected for training run RUN
selected() { python -c "import json,sys; print(json.load(open(sys.argv[1]))['snapshot'])" \
  "$1/selected.json"; }
