"""Keeping old tasks: memory selection and experience distillation.

The policy-distillation KL that replays a memory is an update term: `ecd_robot/rl/policy_kl.py`.
"""

# How Eq. 1's KRR term adds up over the original rows (`experience.DistillConfig`): half the
# sum, as the paper writes it, or half the mean. Here, free of torch, for the config to check.
KRR_REDUCTIONS = ("sum", "mean")

# OFSS's iterations one inner network trains through before a fresh one is drawn: 15 x 20 inner
# steps span the held-out score's 300 training steps (`unrolled.UnrolledConfig`; 1 is the rule
# before it). Here for the config, the command line and the distiller to share.
OFSS_RESET_EVERY = 15
