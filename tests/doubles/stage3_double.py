"""Test double for stage 3: one step that scales the input mesh (input: stage 2, else stage 1)."""

from doubles.double_stage import DoubleStage

NAME = "stage3"
INPUTS = (2, 1)


def build(ctx):
    return DoubleStage(ctx, NAME, 1, 0.01)
