# RECAP with both improvements, taught by a milder expert: ReachExpert noise 0.3 (per dimension, before clipping to
# [-1, 1]) instead of 1.0. Run: python train.py --algo recap --env RecapReach-v0 -conf zoo_configs/recap_mild_expert.yml
RecapReach-v0: &recap
  n_timesteps: 20000
  policy: MlpPolicy
  expert: sb3_recap.envs:ReachExpert
  expert_kwargs: {noise: 0.3}
  labeling: failure_point
  # a reliable human's steps weigh 5x in the policy loss: chosen on tuning seeds 1000/1001 with this expert
  # (success 0.98 against 0.92 at 1.0; benchmarks/results/human_weight_tuning.md). At noise 1, 3.0 did not help.
  fit_kwargs: {human_weight: 5.0}
  intervention: requests
  # the human beside each robot; trigger must match `intervention`
  env_wrapper:
    - sb3_recap.common.wrappers.InterventionWrapper:
        expert: sb3_recap.envs:ReachExpert
        expert_kwargs: {noise: 0.3}
        trigger: requests
  monitor_kwargs: dict(info_keywords=('is_success',))
