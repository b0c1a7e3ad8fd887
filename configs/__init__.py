"""YAML overrides of the typed defaults: avatars, tasks and training runs."""
