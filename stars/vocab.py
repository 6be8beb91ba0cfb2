"""Label vocabularies shared by the simulator, the labeller, the importers and evaluation.

Binary graph labels put the positive class at index 1.
"""

ACTIONS: tuple[str, ...] = ("avoid", "follow", "not_consider", "overtake", "yield")
"""Pedestrian actions toward the robot (SocialNav-SUB's definitions, plus overtake and yield)."""

PAPER_ACTION_SUBSET: tuple[str, ...] = ("avoid", "follow", "not_consider")
"""The classes the paper's SNS macro F1 averages over."""

NODE_LABEL_CAUSE = "cause"
"""Node label: the behaviour mode the simulator gave the pedestrian (ground truth)."""
NODE_LABEL_OBSERVED = "observed"
"""Node label: the action the rule-based labeller reads from the trajectories."""

BINARY: tuple[str, ...] = ("low", "high")
"""Vocabulary of binary robot labels (competence, surprise, intention): positive = "high"."""

ROBOT_LABELS: tuple[str, ...] = ("competence", "surprise", "intention")
"""Graph-level robot labels, the analogue of SEAN Together's binarised ratings."""

SAME_GROUP = "same_group"
"""Pair label: do i and j walk in one group (OpenTraj groups.txt); vocabulary ("no", "yes")."""

DIRECTED_PAIR_LABELS: tuple[str, ...] = ("follows", "yields_to", "observed_follows", "observed_yields_to")
"""Pair labels of a direction (``i`` follows ``j``, ``i`` gives way to ``j``): their items are
the ordered pairs ``(i, j)``, ``i != j``; every other pair label is symmetric (items ``i < j``)."""
