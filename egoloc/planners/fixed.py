"""Fixed policies: the same action at every decision, whatever the robot believes."""


class FixedAction:
    """A policy that always takes action index ``action``."""

    def __init__(self, action):
        self.action = int(action)

    def begin_episode(self, episode):
        pass

    def act(self, scores, episode, greedy=False):
        return self.action
