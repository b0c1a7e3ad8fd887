"""Aim, kneel and prone tasks: phases, contact schedules and targets as data."""
