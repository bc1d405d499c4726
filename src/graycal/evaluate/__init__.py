"""The reference experiments as commands: Monte Carlo, noise study, loop closing."""
