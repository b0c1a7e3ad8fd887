# Kneel and aim, cloned from the sampling MPC with DAgger (docs/policies.md, "Cloning the MPC
# with DAgger"). The action corrects the servo targets of the reference's own actions by at
# most 0.3 rad. The MPC (32 samples, weighted mean at temperature 0.2, on two threads) labels 18
# episodes of its own, then three rounds of 18 in which the policy acts at half the steps; the
# policy is fitted to all pairs after each round. About 22 minutes on 2 cores; no PPO step. On
# the 9 cold-solved kneel references it completes all 9 from the first frame and all 18 noisy
# starts, joint error 2.2-2.7 deg.
task: kneel
control_frequency_hz: 50
include_unconverged: true
reference_state_init: true
residual_rad: 0.3
reward_scales:
  effort: -1.0e-6
  discomfort: -1.0e-6
  ncm_violation: -0.05
  alive: 1.0
total_timesteps: 0
# For PPO after the cloning (--timesteps N), the kneel config's settings.
ppo:
  learning_rate: 1.0e-4
  n_steps: 1024
  batch_size: 256
  log_std_init: -3.0
bc:
  episodes: 18
  expert: mpc
  rounds: 3
  epochs: 60
  mpc:
    threads: 2
