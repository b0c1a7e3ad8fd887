# Kneel and aim, cloned from the sampling MPC with DAgger (docs/policies.md, "Cloning the MPC
# with DAgger" and "An aiming MPC, and the best of the rounds"). The action corrects the servo
# targets of the reference's own actions by at most 0.3 rad. The MPC (32 samples, weighted
# mean at temperature 0.2, the sight line's error weighted from the task's end on) labels 18
# episodes of its own, then four rounds of 18 in which the policy acts at half the steps; the
# policy is fitted to all pairs after each round, and each fit is played alone on the 9
# training references from the first frame and 2 noisy starts. The best of the five fits is
# kept: about 31 minutes on one core, no PPO step. On the 9 cold-solved kneel references it
# completes 26 of those 27 episodes, joint error 2.2 deg, aim error 5.5 deg. The shipped kneel
# policy starts from this recipe with the sight line observed (sight_observation: true) and
# seven rounds, its best fit fine-tuned by PPO at a small noise, and then taught its terminal
# aim correction on a 25-target grid (bc.expert: aim; README, "Kneel policy").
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
  rounds: 4
  epochs: 60
  check_noisy_starts: 2
  keep: best
  mpc:
    aim_weight: 20.0
    threads: 1
