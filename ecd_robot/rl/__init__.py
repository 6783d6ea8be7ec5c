"""Learners: multi-head networks, replay buffers, the SAC update and its settings, behaviour
cloning, and the update-hook contract a continual method plugs into (hooks.py, policy_kl.py).
Nothing here imports the application config or the continual methods (tests/test_structure.py).
"""
