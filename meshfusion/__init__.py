"""meshfusion: text to a clean, manifold, coloured triangle mesh by score distillation."""

__version__ = "0.1.0"
