# The RECAP search again, under the censored likelihood (third edition): the same sampler, tuning seeds and budget as
# search_recap_command.sh; its first trial is the second edition's chosen defaults (enqueued), so the search starts
# from them.
cd /work/main
.venv/bin/python - <<'PY'
import optuna
study = optuna.create_study(storage="sqlite:///logs/search/recap_censored.db", study_name="recap_censored",
                            direction="maximize", load_if_exists=True)
if not study.trials:
    study.enqueue_trial({"learning_rate": 7e-4, "policy_epochs": 20, "policy_reset": True, "pretrain_gradient_steps": 500,
                         "advantage_n_steps": 3, "positive_fraction": 0.4, "correction_labels": "positive",
                         "indicator_dropout": 0.2})
PY
for worker in 1 2; do
  OMP_NUM_THREADS=1 .venv/bin/python train.py --algo recap --env RecapReach-v0 -f logs/search/recap_censored_runs --seed 1000 -n 20000 \
    -optimize --n-trials 10 --n-jobs 1 --sampler tpe --pruner median --n-startup-trials 8 --n-evaluations 1 \
    --eval-episodes 100 --storage sqlite:///logs/search/recap_censored.db --study-name recap_censored --num-threads 1 --verbose 0 \
    > logs/search/recap_censored_worker$worker.log 2>&1 &
  sleep 5
done
wait
