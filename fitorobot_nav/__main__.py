"""`python -m fitorobot_nav` is the `fitorobot-nav` command."""

from fitorobot_nav.cli import main

raise SystemExit(main())
