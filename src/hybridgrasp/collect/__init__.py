"""Rollouts of any planner in worker processes, recorded to MCAP."""
