"""``python -m companion`` is the ``heightfuse`` command."""

from companion.apps.cli import main

raise SystemExit(main())
