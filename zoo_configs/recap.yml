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

# Meta-World v3 (RecapMW-<task>, any of the 50 tasks): the task's scripted policy with noise 0.3 and lapses as the
# human (sb3_recap.envs.MetaWorldExpert), asked on request; "<task>" is filled in from the env id. The budget and the
# human's settings are the RecapReach ones, not yet a Meta-World search (docs/metaworld.md).
RecapMW-<task>:
  n_timesteps: 30000
  policy: MlpPolicy
  expert: sb3_recap.envs:MetaWorldExpert
  expert_kwargs: {task: <task>}
  labeling: failure_point
  intervention: requests
  env_wrapper:
    - sb3_recap.common.wrappers.InterventionWrapper:
        expert: sb3_recap.envs:MetaWorldExpert
        expert_kwargs: {task: <task>}
        trigger: requests
  monitor_kwargs: dict(info_keywords=('is_success',))
