# HG-DAgger taught by the milder expert (ReachExpert noise 0.3 instead of 1.0).
# Run: python train.py --algo hg_dagger --env RecapReach-v0 -conf zoo_configs/hg_dagger_mild_expert.yml
RecapReach-v0:
  n_timesteps: 20000
  policy: MlpPolicy
  expert: sb3_recap.envs:ReachExpert
  expert_kwargs: {noise: 0.3}
  intervention: passive
  env_wrapper:
    - sb3_recap.common.wrappers.InterventionWrapper:
        expert: sb3_recap.envs:ReachExpert
        expert_kwargs: {noise: 0.3}
        trigger: passive
  monitor_kwargs: dict(info_keywords=('is_success',))
