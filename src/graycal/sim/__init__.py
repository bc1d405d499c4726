"""Simulator: reference scenario, smooth trajectories with exact derivatives, measurements."""
