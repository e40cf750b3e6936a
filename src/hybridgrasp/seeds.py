"""The evaluation seeds, named in one place: development seeds for every screen and learning curve, final seeds
for the chosen configurations only.

A clutter evaluation of R rounds on base seed b plays round i on the scene of ``SeedSequence([b, i])``
(``collect.rollout.episode_seed``); ``evaluate``'s S seeds of a column are consecutive base seeds.
"""

DEVELOPMENT_CLUTTER = 160_000
"""Base seed of the development clutter rounds (160000, 160001, ... for several seeds): every screen, ablation
and learning-curve point evaluates here."""
BURNED_FINAL = range(120_000, 120_005)
"""The former final set (``evaluate``'s default base seeds 120000-120004 for 100 rounds): used by dozens of
evaluations and at least one recipe choice, so no number on it counts as held out any more."""
DEVELOPMENT_BASE = 20_000
"""``evaluate``'s default: column n (grasps or rounds per seed) plays base seeds DEVELOPMENT_BASE + 1000 n + s,
s < --seeds (for 100 rounds: 120000-120004, the former final set). Every screen runs here or on
``DEVELOPMENT_CLUTTER``."""
FINAL_BASE = 7_000_000
"""``evaluate --final``: column n plays FINAL_BASE + 1000 n + s, never used before 2026-12-24; each configuration
once, recorded in the ledger (``evaluate.ledger``)."""
