"""The crowd simulator: a PettingZoo environment on pymunk, behaviours, rollouts, ``stars generate``.

- :mod:`sim.env` -- ``CrowdEnv``, the ``ParallelEnv`` (robot + pedestrians, walls, pymunk contacts);
- :mod:`sim.behaviours` -- the social-force walker, the five robot-relative modes, the robot's policy;
- :mod:`sim.rollout` -- ``rollout(env, policies=...)``, robot node attributes, counterfactual pairs;
- :mod:`sim.generate` -- windows -> labelled ``Scenario`` records -> a store (the ``generate`` verb).
"""
