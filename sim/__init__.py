"""The crowd simulator: a PettingZoo environment on pymunk, behaviours, rollouts, ``stars generate``.

- :mod:`sim.env` -- ``CrowdEnv``, the ``ParallelEnv`` (robot + pedestrians, walls, pymunk contacts);
- :mod:`sim.vector` -- ``CrowdVectorEnv``, many such episodes stepped in lockstep, as arrays;
- :mod:`sim.world`, :mod:`sim.geometry`, :mod:`sim.observe` -- the batched state, its shared
  pair and wall geometry, the agents' observations;
- :mod:`sim.behaviours` -- the social-force walker, the five robot-relative modes, the robot's policy;
- :mod:`sim.rollout` -- ``rollout(env, policies=...)``, robot node attributes, counterfactual pairs;
- :mod:`sim.generate` -- windows -> labelled ``Scenario`` records -> a store (the ``generate`` verb);
- :mod:`sim.crowdnav` -- ``stars/CrowdNav-v0``, the robot alone as a Gymnasium env, with metrics;
- :mod:`sim.executors` -- ``stars generate --executor ray``: index-range shards on a Ray cluster.

Importing ``sim`` registers ``stars/CrowdNav-v0`` with Gymnasium (the entry point is a string,
so nothing heavy is imported until ``gymnasium.make``). Gymnasium 1.x discovers no plugins, so
without ``import sim`` name the module in the id: ``gymnasium.make("sim:stars/CrowdNav-v0")``.
"""


def _register_gymnasium() -> None:
    import gymnasium

    if "stars/CrowdNav-v0" not in gymnasium.registry:
        gymnasium.register(id="stars/CrowdNav-v0", entry_point="sim.crowdnav:CrowdNavEnv")


_register_gymnasium()
