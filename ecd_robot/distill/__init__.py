"""Keeping old tasks: memory selection, policy distillation (KL) and experience distillation."""

# How Eq. 1's KRR term adds up over the original rows (`experience.DistillConfig`): half the
# sum, as the paper writes it, or half the mean. Here, free of torch, for the config to check.
KRR_REDUCTIONS = ("sum", "mean")
