# RECAP with both improvements and the flow-matching actor (FlowMlpPolicy: 10 Euler steps, guidance on the velocity).
# Run: python train.py --algo recap --env RecapReach-v0 -conf zoo_configs/recap_flow.yml
# Action chunks: -params acting_kwargs:"dict(guidance=1.0, action_chunk=4, chunk_execution='temporal_ensemble')"
RecapReach-v0:
  n_timesteps: 20000
  policy: FlowMlpPolicy
  # the flow row was measured with the last-iterate fit, plain conditioning and an ordinary last fit; the Gaussian
  # actor's defaults (policy_ema_decay 0.99, guidance 1.5 at deployment, final_policy_epochs 80) were chosen for it
  # and never run on the flow actor
  fit_kwargs: {policy_ema_decay: 0.0, final_policy_epochs: null}
  acting_kwargs: {guidance: 1.0}
  expert: sb3_recap.envs:ReachExpert
  expert_kwargs: {noise: 1.0}
  labeling: failure_point
  intervention: requests
  env_wrapper:
    - sb3_recap.common.wrappers.InterventionWrapper:
        expert: sb3_recap.envs:ReachExpert
        expert_kwargs: {noise: 1.0}
        trigger: requests
  monitor_kwargs: dict(info_keywords=('is_success',))
