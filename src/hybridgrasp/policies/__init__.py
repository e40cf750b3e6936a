"""Grasp planners behind one protocol: random, oracle, heuristic (and learned ones)."""
