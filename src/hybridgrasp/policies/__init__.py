"""Grasp planners behind one protocol: random, oracle, highest, heuristic and the learned ones (ggcnn, hpg, vpg, hac)."""
