"""predyn: predictive dynamics of human motion with contact.

The package joins three parts under one namespace: :mod:`predyn.envs` (the world: the digital
human, its rifle, contact mechanics and tasks), :mod:`predyn.optim` (the predictive-dynamics
solver) and :mod:`predyn.rl` (policies that imitate and generalise the solver).
"""

__version__ = "0.1.0"

import predyn.envs  # noqa: E402, F401  (registers the Gymnasium environments)
