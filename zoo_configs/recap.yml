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
# human (sb3_recap.envs.MetaWorldExpert), asked on request; "<task>" is filled in from the env id. The four labelling
# and fit settings come from a search on pick-place-v3's tuning seeds 100-101 (docs/metaworld.md): Monte Carlo
# advantages, positives only above A = 0, and the policy fitted as long as RecapReach's final fit in every iteration.
# The human's budget is the study's, 5,000 steps, most of it as 70 demonstrations (pick-place: about 4,000 steps;
# push's longer ones spend it all), the rest on requests, and the last fit passes 240 times over the steps: chosen on
# the tuning seeds, confirmed on pick-place's study seeds 0-9 (0.97; docs/metaworld.md, "RECAP+both on the human's
# budget"). Assembly's study budget was 10,000 (-params max_human_steps:10000). The env-step budget is not searched.
# The robot asks on the value's failure risk, not on the ensemble's disagreement (RECAP's default): its AUROC for
# "fails from here" is 0.79x the Monte Carlo ceiling against 0.48x, on the final policies of tuning seeds 100-101,
# both bands; on assembly's study seed 1, 0.90x against 0.50x (docs/metaworld.md, ninth sitting). The study's
# RECAP+both rows were run asking on novelty, before this choice.
RecapMW-<task>:
  n_timesteps: 30000
  policy: MlpPolicy
  request_kwargs: {request_on: risk}
  labeling_kwargs: {advantage_n_steps: null, min_advantage: 0.0}
  pretrain_gradient_steps: 5000
  policy_epochs: 80.0
  fit_kwargs: {final_policy_epochs: 240.0}
  n_demo_episodes: 70
  max_human_steps: 5000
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
