"""Policies (PPO) that imitate the solver's references and generalise them.

- :mod:`predyn.rl.dataset`: reference datasets (the solver over a grid or a random sample of
  targets and avatars, warm-started from neighbours, resumable, locally or on Ray);
- :mod:`predyn.rl.config`: the typed training configuration and its YAML overrides;
- :mod:`predyn.rl.scenarios`: the training environments (references drawn per reset, hidden
  reference, task clock, joint tracking) and the PD-inverted reference actions;
- :mod:`predyn.rl.train`: PPO with behaviour-cloning warm start, checkpoints, TensorBoard logs;
- :mod:`predyn.rl.mpc`: sampling MPC on the simulator around a reference, the expert that
  :mod:`predyn.rl.cloning` (behaviour cloning, DAgger) imitates;
- :mod:`predyn.rl.aim_correction`: the terminal aim correction through the simulator, at
  evaluation or as the expert that teaches a policy to aim (``bc.expert: aim``);
- :mod:`predyn.rl.evaluate`: a policy against the solver on held-out targets;
- :mod:`predyn.rl.cli`: the ``dataset``, ``train`` and ``eval`` subcommands of ``predyn``.

Trained policies are in ``policies/`` (``aim.zip``, ``aim_fine.zip`` fine-tuned from it for
precision, ``kneel.zip`` and ``prone.zip``; each ``.json`` says how it was trained and holds
its evaluation).
"""
