"""Test double for stage 1 (reads config.stage1.steps and .lr)."""

from doubles.double_stage import DoubleStage

NAME = "stage1"
INPUTS = ()


def build(ctx):
    return DoubleStage(ctx, NAME, ctx.config.stage1.steps, ctx.config.stage1.lr)
