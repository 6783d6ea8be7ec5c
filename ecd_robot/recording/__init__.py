"""Rollout recording (MCAP) and reading."""
