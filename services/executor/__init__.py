"""Executor: the only writer to the robot. Pure cores (``ik``, ``motions``, ``safety``) plus a
thin node around them."""
