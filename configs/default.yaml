# The default run. The values live in one place, the dataclasses of meshfusion/config.py
# (each option documented there and in `meshfusion run --help`); this file only holds
# deliberate departures from them, and has none. Presets (fast.yaml, quality.yaml) are
# short overrides applied on top of it.
{}
