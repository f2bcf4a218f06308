"""nav_core: decentralised prioritised navigation functions (the paper's NF law), vectorised."""
from .field import evaluate_field, evaluate_field_pairs, field_on_grid
from .params import MotionLimits, NFParams, StepConfig

__all__ = ["NFParams", "MotionLimits", "StepConfig", "evaluate_field", "evaluate_field_pairs", "field_on_grid"]
