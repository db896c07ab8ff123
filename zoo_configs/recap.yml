# RECAP with both improvements (failure point detection + active intervention requests) on RecapReach-v0.
# Variants: recap_original.yml, recap_fpd.yml, recap_air.yml (or -params labeling:"'trajectory'" ...).
RecapReach-v0: &recap
  n_timesteps: 20000
  policy: MlpPolicy
  expert: sb3_recap.envs:ReachExpert
  expert_kwargs: {noise: 1.0}
  labeling: failure_point
  intervention: requests
  # the human beside each robot; trigger must match `intervention`
  env_wrapper:
    - sb3_recap.common.wrappers.InterventionWrapper:
        expert: sb3_recap.envs:ReachExpert
        expert_kwargs: {noise: 1.0}
        trigger: requests
  monitor_kwargs: dict(info_keywords=('is_success',))
