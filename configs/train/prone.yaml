# Go prone. `predyn dataset` does not cover prone (one `predyn solve prone` takes about 15
# minutes), so this configuration imitates no reference: the policy learns from the task's
# rewards alone (contacts, effort, discomfort, margins), with targets and avatars drawn at
# every reset. `--references DIR` trains on solved motions instead.
task: prone
control_frequency_hz: 50
target_low: [8.0, -2.0, 0.2]
target_high: [12.0, 2.0, 0.4]
avatars: [santos, santos_a, santos_c, sophia]
reward_scales:
  effort: -1.0e-6
  discomfort: -1.0e-6
  ncm_violation: -0.05
  alive: 1.0
total_timesteps: 300000
ppo:
  learning_rate: 3.0e-4
  n_steps: 1024
  batch_size: 256
  log_std_init: -2.5
