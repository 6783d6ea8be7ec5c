"""Keeping old tasks: memory selection, policy distillation (KL) and experience distillation."""
