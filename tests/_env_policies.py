"""Plain ``module:callable`` policies for the policy-eval tests: functions of the observation
history only, no fte import (what a user's policy file looks like)."""

import numpy as np

n_obs_steps = 2


def hold(obs):
    """Stay where the last observation says the tool is (delta layout): a chunk of 4 actions."""
    s = obs["lowdim_ee_states"]
    assert s.ndim == 2 and s.shape[1] == 10  # (n_obs_steps, 10), oldest first
    a = np.zeros((4, 10), np.float32)
    a[:, 3:9] = [1, 0, 0, 0, 1, 0]
    a[:, 9] = s[-1, 9]
    return a


hold.n_obs_steps = 3
hold.n_action_steps = 2


class ChattyHold:
    """A class policy for a worker process: built from the environment's description
    (``env_info``), prints to stdout on every call (which must not reach the protocol pipe)."""

    n_obs_steps = 2
    n_action_steps = 3

    def __init__(self, env_info, chunk=3):
        assert env_info["action_dim"] == 10 and env_info["observation"]["lowdim_ee_states"]["shape"] == [10]
        self.chunk = int(chunk)
        self.resets = 0

    def reset(self):
        self.resets += 1

    def __call__(self, obs):
        print("ChattyHold called", self.resets, obs["lowdim_ee_states"].shape)
        return np.repeat(hold(obs)[:1], self.chunk, axis=0)


def broken(obs):
    raise RuntimeError("this policy always fails")
