"""Soft actor-critic: multi-head networks, replay buffers and the SAC update."""
