"""Integrations with other frameworks, each imported on its own (``interferometer_gym.integrations.rllib``).

Importing this package imports none of those frameworks.
"""
