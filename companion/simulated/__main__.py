"""``python -m companion.simulated``: the simulated autopilot's command line."""

from companion.simulated.cli import main

raise SystemExit(main())
