"""ecd: continual robot learning with Experience Consistency Distillation, and UR5e deployment."""

__version__ = "0.1.0"
