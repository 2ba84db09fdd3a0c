"""Belief search: a posterior over the goal's cell, planned against the remaining budget.

* :mod:`.model`: the prior (the track's episode distribution given the start), the learned
  likelihood of the goal's offset from a visited patch, and the posterior update;
* :mod:`.planner`: the batched best-path search that maximises the probability of reaching the
  goal within the steps left;
* :mod:`.agent`: the ``belief`` agent and its ablations;
* :mod:`.train`: ``agl-bench train --agent belief``;
* :mod:`.render`: a picture of the posterior over an episode.

See ``docs/belief.md``.
"""
