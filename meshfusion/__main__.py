"""``python -m meshfusion`` is the ``meshfusion`` command."""

from meshfusion.cli import main

raise SystemExit(main())
