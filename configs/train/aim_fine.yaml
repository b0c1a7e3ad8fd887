# Aim while standing, fine-tuned for precision: starts from the trained aim policy and adds the
# 1-degree aim kernel (aim_fine) to the 5-degree one, with less action noise, so that the last
# degrees of aim error earn reward. Pass the references with --references.
task: aim
init_policy: rl/policies/aim.zip
control_frequency_hz: 50
reference_state_init: true
observe_reference: false
reward_scales:
  effort: -1.0e-6
  discomfort: -1.0e-6
  ncm_violation: -0.05
  alive: 1.0
  aim: 1.0
  aim_fine: 2.0
total_timesteps: 50000
checkpoint_every: 10000
ppo:
  learning_rate: 5.0e-5
  target_kl: 0.02
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  log_std_init: -3.5
  net_arch: [128, 128]
bc:
  episodes: 0
