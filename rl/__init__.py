"""Policies (PPO) that imitate the solver's references and generalise them."""
