# Shell helpers of the commands here, sourced by them (not run on its own).
# selected RUN: the snapshot that benchmarks/learning_curves.py selected for training run RUN
selected() { python -c "import json,sys; print(json.load(open(sys.argv[1]))['snapshot'])" \
  "$1/selected.json"; }
# training_note RUN...: a line per training run on how far it trained, for the tables that
# show its selected snapshot: the label of its stopping rule where it was trained by
# benchmarks/train_until_converged.py (reactvla_bench/convergence.py); otherwise a run
# selected at the last snapshot of its budget is labelled not converged (its validation may
# still have been improving)
training_note() { python - "$@" <<'PY'
import json, pathlib, sys
for run in map(pathlib.Path, sys.argv[1:]):
    chosen = json.loads((run / "selected.json").read_text())
    if "training" in chosen:
        print(f"- Training: `{run.name}` {chosen['training']['label']}")
        continue
    # the last step trained, from the training log (committed with the selected snapshot)
    *_, final = (run / "training" / "log.csv").read_text().split()
    last = int(final.split(",")[0])
    verdict = ("the last snapshot of its budget: not converged" if chosen["step"] == last
               else f"of {last} steps trained")
    print(f"- Training: `{run.name}` selected by {chosen['rule']} at step {chosen['step']} "
          f"({chosen['score']} {chosen['validation_score']:g} % on the validation seeds), "
          f"{verdict}.")
PY
}
