"""``python -m companion`` is the ``heightfuse`` command."""

from companion.cli import main

raise SystemExit(main())
