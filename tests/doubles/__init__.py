"""Test-double stages (not product code): tiny torch optimisations driven by the real runner.

The CLI reaches them only through the test-only env var MESHFUSION_TEST_STAGE_MODULES
(see stages/__init__.py), with ``tests/`` on PYTHONPATH.
"""
