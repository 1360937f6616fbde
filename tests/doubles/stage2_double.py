"""Test double for stage 2 (reads config.stage2.steps and .lr; input: stage 1's mesh)."""

from doubles.double_stage import DoubleStage

NAME = "stage2"
INPUTS = (1,)


def build(ctx):
    return DoubleStage(ctx, NAME, ctx.config.stage2.steps, ctx.config.stage2.lr)
