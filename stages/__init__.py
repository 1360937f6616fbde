"""Stage programs: thin modules that build a ``meshfusion.runner.Stage`` from a ``StageContext``.

Each module exposes ``NAME`` ("stage1"...), ``INPUTS`` (earlier stage numbers it can read from,
preferred first) and ``build(ctx) -> Stage``. Stages never import each other; stage N hands
stage N+1 an artifact on disk (its final mesh, recorded in run.json).
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

from meshfusion.errors import UserError

STAGE_MODULES: dict[int, str] = {
    1: "stages.stage1_nerf",
    2: "stages.stage2_dmtet",
    3: "stages.stage3_mesh",
}

STAGE_TITLES: dict[int, str] = {1: "coarse NeRF (SDS)", 2: "DMTet refinement", 3: "mesh cleanup"}

TEST_OVERRIDE_ENV = "MESHFUSION_TEST_STAGE_MODULES"
"""TEST-ONLY: ``"1=doubles.stage1_double,2=doubles.stage2_double"`` replaces entries of
STAGE_MODULES so the CLI can drive test-double stages (tests/doubles/). Never set it in use."""


def _module_table() -> dict[int, str]:
    table = dict(STAGE_MODULES)
    override = os.environ.get(TEST_OVERRIDE_ENV, "").strip()
    for item in filter(None, (s.strip() for s in override.split(","))):
        number, _, module = item.partition("=")
        table[int(number)] = module.strip()
    return table


def load_stage_module(number: int) -> ModuleType:
    """Import the module of stage ``number``; a stage that is not written yet is a UserError."""
    table = _module_table()
    if number not in table:
        raise UserError(f"there is no stage {number} (stages are {', '.join(map(str, sorted(table)))})")
    name = table[number]
    try:
        module = importlib.import_module(name)
    except ModuleNotFoundError as e:
        if e.name is not None and (name == e.name or name.startswith(e.name + ".")):
            raise UserError(f"stage {number} ({STAGE_TITLES.get(number, name)}) is not available yet: {name} is missing") from None
        raise
    for attr in ("NAME", "INPUTS", "build"):
        if not hasattr(module, attr):
            raise RuntimeError(f"stage module {name} lacks {attr}")
    return module
