# HG-DAgger, the imitation peer of RECAP on the same loop: the same passive human (noise 1), demonstrations, budget and
# policy class; the policy is fitted on the human's steps only. Run: python train.py --algo hg_dagger --env RecapReach-v0
RecapReach-v0:
  n_timesteps: 20000
  policy: MlpPolicy
  expert: sb3_recap.envs:ReachExpert
  expert_kwargs: {noise: 1.0}
  intervention: passive
  env_wrapper:
    - sb3_recap.common.wrappers.InterventionWrapper:
        expert: sb3_recap.envs:ReachExpert
        expert_kwargs: {noise: 1.0}
        trigger: passive
  monitor_kwargs: dict(info_keywords=('is_success',))

# Meta-World v3 (RecapMW-<task>): the same lapsing human (MetaWorldExpert, noise 0.3), watching passively; "<task>"
# is filled in from the env id. Pre-trained as long as RECAP's Meta-World section (BC on 20 demonstrations: 0.17 at
# 500 steps, 0.34-0.85 at 5,000 on tuning seeds 100-101); no search of its own yet.
RecapMW-<task>:
  n_timesteps: 30000
  policy: MlpPolicy
  pretrain_gradient_steps: 5000
  expert: sb3_recap.envs:MetaWorldExpert
  expert_kwargs: {task: <task>}
  intervention: passive
  env_wrapper:
    - sb3_recap.common.wrappers.InterventionWrapper:
        expert: sb3_recap.envs:MetaWorldExpert
        expert_kwargs: {task: <task>}
        trigger: passive
  monitor_kwargs: dict(info_keywords=('is_success',))
