"""A policy to score: python -m experiments.evaluate --suite held_out --policy my_policy:make
(run from this directory, or with it on PYTHONPATH). Replace the body of predict with yours."""

from controllers import controller_class


class MyPolicy:
    def __init__(self, env):  # env: one env of the suite, with its spaces and vehicle
        self.base = controller_class("force").from_env(env)  # e.g. start from the report's

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        actions, _ = self.base.predict(obs, state, episode_start, deterministic)  # obs: (n, obs_dim)
        return actions, state  # state: your recurrent state, handed back at the next step


make = MyPolicy  # factory(env) -> an object with SB3's predict
