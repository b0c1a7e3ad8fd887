# Go prone, cloned from the sampling MPC with DAgger as kneel_mpc.yaml does (docs/policies.md,
# "Going prone with the MPC's clone"). The action corrects the servo targets of the
# going-prone reference's own actions by at most 0.3 rad. The MPC keeps the tracked points
# within 0.15 m of the reference (margin_m) and the bodies that may not touch the ground off
# it (clearance_weight). It labels 12 episodes of its own, then seven rounds of 12 in which the
# policy acts at half the steps; each fit is played alone from the first frame and 4 noisy
# starts, and the best is kept: about 80 minutes on one core. Episodes are going prone and a
# 0.5 s hold (275 steps at 50 Hz).
task: prone
control_frequency_hz: 50
include_unconverged: false
reference_state_init: true
residual_rad: 0.3
reward_scales:
  effort: -1.0e-6
  discomfort: -1.0e-6
  ncm_violation: -0.05
  alive: 1.0
total_timesteps: 0
ppo:
  learning_rate: 1.0e-4
  n_steps: 1024
  batch_size: 256
  log_std_init: -3.0
bc:
  episodes: 12
  expert: mpc
  rounds: 7
  epochs: 60
  check_noisy_starts: 4
  keep: best
  mpc:
    margin_m: 0.15
    clearance_weight: 3000.0
    threads: 1
