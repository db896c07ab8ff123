# SAC with demonstrations and corrections in its replay (HIL-SERL / RLPD style, sb3_recap.sacfd.SACfD) on
# RecapReach-v0: the same 20 noisy-expert demonstrations and the same passive human as recap_fpd.yml, the human's
# transitions in a separate buffer sampled 50/50 with the online ones. SAC settings of sac.yml. Reward: the dense one,
# from a two-setting sweep (study/diagnoses/baseline_sweep.py --algos sacfd, seed 0, 20k steps): dense 0.97 success vs
# RECAP's step-count reward (-1 a step, -C_fail at failure) 0.40.
RecapReach-v0:
  n_timesteps: 20000
  policy: MlpPolicy
  env_kwargs: {reward_type: dense}
  n_demo_episodes: 20
  demonstration_fraction: 0.5
  learning_starts: 0
  learning_rate: 0.0003
  batch_size: 256
  gamma: 0.95
  buffer_size: 100000
  policy_kwargs: dict(net_arch=[256, 256])
  env_wrapper:
    - sb3_recap.common.wrappers.InterventionWrapper:
        expert: sb3_recap.envs:ReachExpert
        expert_kwargs: {noise: 1.0}
        trigger: passive
  monitor_kwargs: dict(info_keywords=('is_success',))
