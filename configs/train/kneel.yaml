# Kneel and aim. The kneel solve converges (about 5 minutes cold, seconds warm in a dataset);
# targets whose solve does not are kept too, as their last iterates (include_unconverged).
task: kneel
control_frequency_hz: 50
include_unconverged: true
reference_state_init: true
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
bc:
  episodes: 20
