"""Grasp planners behind one protocol: random, oracle, highest, heuristic and the learned ggcnn, hpg, vpg, hac."""
