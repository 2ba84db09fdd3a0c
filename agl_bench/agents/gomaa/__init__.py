"""GOMAA-Geo (Sarkar et al. 2024): GASP-pretrained causal transformer plus a PPO planner.

* :mod:`.gasp`: the position feature, the GASP model over ``[goal, obs0, a0, obs1, ...]`` and its
  pretraining on random walks (binary cross-entropy against the distance-reducing actions);
* :mod:`.planner`: the planner stage, MaskablePPO on the frozen GASP latent of the last token;
* :mod:`.agent`: the registered agents, ``gomaa`` and its ablations (``mask-gomaa``,
  ``gomaa-goalblind``, ``llm-geo``, ``gomaa-sparse``, ``gomaa-nohistory``);
* :mod:`.train`: the ``agl-bench train --agent gomaa`` entry point (both stages or one).

Nothing here imports torch or transformers at module import time.
"""
