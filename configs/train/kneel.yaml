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
# Kneel episodes played with the reference's actions are short (they leave the reference's
# path within 1.5 s): 20 episodes gave 699 cloning pairs, whose policy fell after 9 steps
# from the first frame; 400 give about 13,500, whose policy follows the reference's own
# actions (75 steps). The smaller step size and noise kept more of that: 62-70 % of the
# episodes falling in the last 100,000 of 300,032 steps, where 3e-4 and -2.5 were at 85-94 %
# and drifting from the reference (joint error 3.6 to 8.7 deg) after 74,000.
ppo:
  learning_rate: 1.0e-4
  n_steps: 1024
  batch_size: 256
  log_std_init: -3.0
bc:
  episodes: 400
