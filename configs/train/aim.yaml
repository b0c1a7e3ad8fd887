# Aim while standing: imitate standing-aim references (predyn solve aim, predyn dataset aim).
# Only overrides of predyn.rl.config.TrainConfig; pass references with --references.
task: aim
control_frequency_hz: 50
reference_state_init: true
observe_reference: false
# Staying up first: with the default weights (effort -5e-5, ncm_violation -0.5, alive 0.1) a
# falling step costs more than a standing one earns, so ending an episode early pays.
reward_scales:
  effort: -1.0e-6
  discomfort: -1.0e-6
  ncm_violation: -0.05
  alive: 1.0
  aim: 1.0
total_timesteps: 200000
checkpoint_every: 20000
# PPO fine-tunes the cloned policy: a small step size keeps it from unlearning the posture.
ppo:
  learning_rate: 1.0e-4
  target_kl: 0.03
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  log_std_init: -2.5
  net_arch: [128, 128]
bc:
  episodes: 20
  epochs: 30
